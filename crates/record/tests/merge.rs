//! Merging the controller's and the plant's recordings into one file ordered by log time.

mod common;

use common::*;
use rtdrive_record::*;

#[test]
fn merge_interleaves_both_files_by_log_time() {
    let dir = temp_dir("merge");
    let controller = dir.join("controller.mcap");
    let plant = dir.join("plant.mcap");
    let merged = dir.join("merged.mcap");
    let options = RecorderOptions {
        chunk_size: 4 * 1024,
        ..Default::default()
    };

    let info = RunInfo::new("controller").attach_toml("scenario.toml", "c = 1\n");
    let mut c = Recorder::create(&controller, options.clone(), info).unwrap();
    let info = RunInfo::new("plant").attach_toml("service.toml", "p = 1\n");
    let mut p = Recorder::create(&plant, options.clone(), info).unwrap();
    let n = 2_000u64;
    for k in 0..n {
        let t = 1_000_000 * (k + 1);
        // The plant ticks at t; the controller's records follow 251–262.5 µs later.
        p.write(&plant_tick(k, t)).unwrap();
        for r in cycle(k, t) {
            c.write(&r).unwrap();
        }
        if k == 1_000 {
            // Same log time in both files: the controller (first input) comes first.
            c.write(&Record::ControllerEvent(Event::new(
                EventKind::StaleBegan,
                t,
                1.0,
            )))
            .unwrap();
            p.write(&Record::PlantEvent(Event::new(
                EventKind::WatchdogTripped,
                t,
                1.0,
            )))
            .unwrap();
        }
    }
    c.finish().unwrap();
    p.finish().unwrap();

    let summary = merge(&[&controller, &plant], &merged, &options).unwrap();
    assert!(summary.truncated_inputs.is_empty());
    assert_eq!(summary.counts["/rtdrive/plant/tick"], n);
    assert_eq!(summary.counts["/rtdrive/controller/state"], n);

    let back = read_file(&merged).unwrap();
    assert!(back.truncated.is_none());
    assert_eq!(back.messages.len() as u64, 4 * n + 2);
    assert!(
        back.messages
            .windows(2)
            .all(|w| w[0].log_time_ns <= w[1].log_time_ns),
        "ordered by log time"
    );
    // Each plant tick k precedes the controller's state of cycle k, which precedes tick k+1.
    let order: Vec<Topic> = back
        .messages
        .iter()
        .map(|m| m.record.topic())
        .filter(|t| matches!(t, Topic::PlantTick | Topic::State))
        .collect();
    for pair in order.chunks(2) {
        assert_eq!(pair, [Topic::PlantTick, Topic::State]);
    }
    // The tie: equal log times keep the order of the inputs.
    let tie: Vec<Topic> = back
        .messages
        .iter()
        .filter(|m| m.log_time_ns == 1_000_000 * 1_001)
        .map(|m| m.record.topic())
        .collect();
    assert_eq!(
        tie,
        [Topic::ControllerEvent, Topic::PlantTick, Topic::PlantEvent]
    );
    // Attachments and metadata of both inputs.
    let names: Vec<_> = back.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["scenario.toml", "service.toml"]);
    let roles: Vec<_> = back
        .metadata
        .iter()
        .filter(|(n, _)| n == "rtdrive.run")
        .map(|(_, m)| m["role"].as_str())
        .collect();
    assert_eq!(roles, ["controller", "plant"]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn merge_takes_the_complete_chunks_of_a_truncated_input() {
    let dir = temp_dir("merge-trunc");
    let a = dir.join("a.mcap");
    let b = dir.join("b.mcap");
    let out = dir.join("out.mcap");
    let options = RecorderOptions {
        chunk_size: 4 * 1024,
        ..Default::default()
    };
    let mut ra = Recorder::create(&a, options.clone(), RunInfo::new("controller")).unwrap();
    let mut rb = Recorder::create(&b, options.clone(), RunInfo::new("plant")).unwrap();
    for k in 0..1_000u64 {
        for r in cycle(k, 1_000_000 * (k + 1)) {
            ra.write(&r).unwrap();
        }
        rb.write(&plant_tick(k, 1_000_000 * (k + 1))).unwrap();
    }
    ra.finish().unwrap();
    rb.finish().unwrap();
    // Cut b in the middle, as if the plant had been killed.
    let bytes = std::fs::read(&b).unwrap();
    std::fs::write(&b, &bytes[..bytes.len() / 2]).unwrap();
    let recovered = read_file(&b).unwrap().messages.len() as u64;
    assert!(recovered > 100 && recovered < 1_000, "{recovered}");

    let summary = merge(&[&a, &b], &out, &options).unwrap();
    assert_eq!(summary.truncated_inputs, std::slice::from_ref(&b));
    assert_eq!(summary.counts["/rtdrive/plant/tick"], recovered);
    let back = read_file(&out).unwrap();
    assert!(back.truncated.is_none());
    assert_eq!(back.messages.len() as u64, 3_000 + recovered);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn merging_a_file_that_is_not_mcap_fails_with_its_path() {
    let dir = temp_dir("merge-bad");
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, b"hello").unwrap();
    let err = merge(&[&bad], dir.join("out.mcap"), &RecorderOptions::default()).unwrap_err();
    assert!(matches!(err, MergeError::NotMcap { .. }), "{err}");
    assert!(err.to_string().contains("bad.mcap"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A message further behind its input's newest than the merge window is still merged, where it
/// is met, and counted; within the window the output stays in log-time order.
#[test]
fn a_message_beyond_the_merge_window_is_kept_and_counted_as_out_of_order() {
    let dir = temp_dir("window");
    let (a, b, out) = (dir.join("a.mcap"), dir.join("b.mcap"), dir.join("out.mcap"));
    let options = RecorderOptions::default();
    let mut ra = Recorder::create(&a, options.clone(), RunInfo::new("controller")).unwrap();
    let mut rb = Recorder::create(&b, options.clone(), RunInfo::new("plant")).unwrap();
    let s = 1_000_000_000u64;
    for k in 0..100u64 {
        rb.write(&plant_tick(k, 10 * s + k * 100_000_000)).unwrap();
    }
    // Input a: 10 s … 20 s, then one record 1 s behind (inside the window), then one 5 s
    // behind (outside it).
    for k in 0..100u64 {
        ra.write(&Record::ControllerEvent(Event::new(
            EventKind::StaleBegan,
            10 * s + k * 100_000_000 + 1,
            0.0,
        )))
        .unwrap();
    }
    let late_inside = Event::new(EventKind::StaleEnded, 19 * s, 0.0);
    let late_outside = Event::new(EventKind::StaleEnded, 15 * s, 0.0);
    ra.write(&Record::ControllerEvent(late_inside)).unwrap();
    ra.write(&Record::ControllerEvent(late_outside)).unwrap();
    ra.finish().unwrap();
    rb.finish().unwrap();

    let summary = merge(&[&a, &b], &out, &options).unwrap();
    assert_eq!(summary.out_of_order, 1, "{summary:?}");
    let back = read_file(&out).unwrap();
    assert_eq!(back.messages.len(), 202);
    let times: Vec<u64> = back.messages.iter().map(|m| m.log_time_ns).collect();
    let unordered = times.windows(2).filter(|w| w[0] > w[1]).count();
    assert_eq!(unordered, 1, "only the late one is out of place");
    assert!(times.contains(&(19 * s)) && times.contains(&(15 * s)));
}
