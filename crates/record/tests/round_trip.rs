//! Round trips through the recorder and the reader: values, counts, attachments, rotation.

mod common;

use common::*;
use rtdrive_record::*;

#[test]
fn every_record_round_trips_through_protobuf_bit_exact() {
    let records = one_of_each(1_000);
    let topics: std::collections::BTreeSet<_> = records.iter().map(Record::topic).collect();
    assert_eq!(
        topics.len(),
        Topic::ALL.len(),
        "one_of_each covers every topic"
    );
    for r in &records {
        let back = Record::decode(r.topic(), &r.encode()).unwrap();
        assert_same(r, &back);
    }
}

#[test]
fn special_floats_survive_a_file_bit_for_bit() {
    let dir = temp_dir("special");
    let path = dir.join("run.mcap");
    let mut rec =
        Recorder::create(&path, RecorderOptions::default(), RunInfo::new("test")).unwrap();
    let records = one_of_each(5_000);
    for r in &records {
        rec.write(r).unwrap();
    }
    rec.finish().unwrap();

    let back = read_file(&path).unwrap();
    assert!(back.truncated.is_none());
    assert_eq!(back.messages.len(), records.len());
    for (r, m) in records.iter().zip(&back.messages) {
        assert_same(r, &m.record);
        assert_eq!(m.log_time_ns, r.log_time_ns());
        assert_eq!(m.publish_time_ns, r.publish_time_ns());
    }

    // Spot checks of the bits themselves, field by field.
    let Record::State(s) = &back.of(Topic::State).next().unwrap().record else {
        unreachable!()
    };
    assert_eq!(s.x.to_bits(), NAN_PAYLOAD.to_bits());
    assert_eq!(s.v.to_bits(), NEG_NAN.to_bits());
    assert_eq!(s.y, f64::INFINITY);
    assert_eq!(s.theta, f64::NEG_INFINITY);
    assert_eq!(s.sim_time_s.to_bits(), (-0.0f64).to_bits());
    assert_eq!(s.omega.to_bits(), SUBNORMAL.to_bits());
    let payload = s.sample();
    assert_eq!(payload.x.to_bits(), NAN_PAYLOAD.to_bits());

    let Record::Command(c) = &back.of(Topic::Command).next().unwrap().record else {
        unreachable!()
    };
    assert_eq!(c.u0.to_bits(), (-0.0f64).to_bits());
    assert_eq!(c.command().u[1].to_bits(), NAN_PAYLOAD.to_bits());
    assert_eq!(c.timing().wake_lateness_ns, -1234);

    let Record::Estimates(e) = &back.of(Topic::Estimates).next().unwrap().record else {
        unreachable!()
    };
    assert_eq!(e.wheel_radius.map(f64::to_bits), Some((-0.0f64).to_bits()));
    assert_eq!(e.axle_length, None);
    assert_eq!(e.mass.map(f64::to_bits), Some(NAN_PAYLOAD.to_bits()));

    let Record::ControllerStatus(cs) = &back.of(Topic::ControllerStatus).next().unwrap().record
    else {
        unreachable!()
    };
    let status: rtdrive_ipc::ControllerStatus = cs.into();
    assert_eq!(status.estimates[2].to_bits(), NAN_PAYLOAD.to_bits());
    assert_eq!(status.wake_max_ns, u64::MAX);

    let Record::ControllerEvent(ev) = &back.of(Topic::ControllerEvent).next().unwrap().record
    else {
        unreachable!()
    };
    assert_eq!(ev.event_kind(), EventKind::InvalidState);
    assert_eq!(ev.reason, "x is NaN");
    assert_eq!(ev.value.map(f64::to_bits), Some((-0.0f64).to_bits()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_compression_reads_back_bit_exact_and_says_which_it_is() {
    let dir = temp_dir("compressions");
    let records = one_of_each(2_000);
    for (compression, name) in [
        (Compression::Zstd, "zstd"),
        (Compression::Lz4, "lz4"),
        (Compression::None, ""),
    ] {
        let path = dir.join(format!("run-{compression:?}.mcap"));
        let options = RecorderOptions {
            compression,
            chunk_size: 1024,
            ..Default::default()
        };
        let mut rec = Recorder::create(&path, options, RunInfo::new("test")).unwrap();
        for r in &records {
            rec.write(r).unwrap();
        }
        rec.finish().unwrap();
        let back = read_file(&path).unwrap();
        assert!(back.truncated.is_none(), "{compression:?}");
        assert_eq!(back.messages.len(), records.len(), "{compression:?}");
        for (r, m) in records.iter().zip(&back.messages) {
            assert_same(r, &m.record);
        }
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(
            summary.chunk_indexes.len() > 1,
            "{compression:?}: one chunk only"
        );
        for c in &summary.chunk_indexes {
            assert_eq!(c.compression, name, "{compression:?}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn counts_per_channel_agree_between_writer_reader_and_summary() {
    let dir = temp_dir("counts");
    let path = dir.join("run.mcap");
    let options = RecorderOptions {
        chunk_size: 16 * 1024,
        ..Default::default()
    };
    let mut rec = Recorder::create(&path, options, RunInfo::new("controller")).unwrap();
    let n = 5_000u64;
    for k in 0..n {
        let t = 1_000_000 * k;
        for r in cycle(k, t) {
            rec.write(&r).unwrap();
        }
        if k.is_multiple_of(100) {
            rec.write(&Record::ControllerEvent(Event::new(
                EventKind::DeadlineMiss,
                t + 300_000,
                0.0,
            )))
            .unwrap();
        }
    }
    assert_eq!(rec.counts()["/rtdrive/controller/state"], n);
    let summary = rec.finish().unwrap();
    let expected: std::collections::BTreeMap<String, u64> = [
        ("/rtdrive/controller/state", n),
        ("/rtdrive/controller/command", n),
        ("/rtdrive/controller/estimates", n),
        ("/rtdrive/controller/events", n / 100),
    ]
    .into_iter()
    .map(|(t, c)| (t.to_string(), c))
    .collect();
    assert_eq!(summary.counts, expected);
    assert_eq!(summary.files.len(), 1);

    let back = read_file(&path).unwrap();
    assert_eq!(back.counts, expected);
    assert_eq!(back.unknown, 0);

    // The MCAP summary section (statistics record) says the same.
    let bytes = std::fs::read(&path).unwrap();
    let mcap_summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("summary section");
    let stats = mcap_summary.stats.expect("statistics");
    assert_eq!(stats.message_count, 3 * n + n / 100);
    assert!(
        stats.chunk_count > 10,
        "small chunks: {}",
        stats.chunk_count
    );
    for (id, count) in &stats.channel_message_counts {
        let topic = &mcap_summary.channels[id].topic;
        assert_eq!(expected[topic.as_str()], *count, "{topic}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn attachments_and_metadata_describe_the_run() {
    let dir = temp_dir("attach");
    let path = dir.join("run.mcap");
    let info = RunInfo::new("plant")
        .attach_toml("scenario.toml", "[plant]\nrate_hz = 1000\n")
        .attach_toml("service.toml", "[ipc]\ninstance = \"t\"\n")
        .build_key("git_rev", "abc123");
    let mut rec = Recorder::create(&path, RecorderOptions::default(), info).unwrap();
    rec.write(&one_of_each(1)[0]).unwrap();
    rec.finish().unwrap();
    let back = read_file(&path).unwrap();
    let names: Vec<_> = back.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["scenario.toml", "service.toml"]);
    assert_eq!(back.attachments[0].media_type, "application/toml");
    assert_eq!(back.attachments[0].data, b"[plant]\nrate_hz = 1000\n");
    assert_eq!(back.metadata("rtdrive.run").unwrap()["role"], "plant");
    let build = back.metadata("rtdrive.build").unwrap();
    assert_eq!(build["git_rev"], "abc123");
    assert_eq!(build["rtdrive_record_version"], env!("CARGO_PKG_VERSION"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn size_cap_rotates_into_numbered_complete_files() {
    let dir = temp_dir("rotate");
    let path = dir.join("run.mcap");
    let options = RecorderOptions {
        chunk_size: 8 * 1024,
        max_file_bytes: Some(64 * 1024),
        ..Default::default()
    };
    let info = RunInfo::new("controller").attach_toml("scenario.toml", "x = 1\n");
    let mut rec = Recorder::create(&path, options, info).unwrap();
    let n = 20_000u64;
    for k in 0..n {
        for r in cycle(k, 1_000_000 * k) {
            rec.write(&r).unwrap();
        }
    }
    let summary = rec.finish().unwrap();
    assert!(summary.files.len() >= 3, "{} files", summary.files.len());
    assert_eq!(summary.files[0].path, path);
    assert_eq!(summary.files[1].path, dir.join("run-001.mcap"));
    assert_eq!(summary.files[2].path, dir.join("run-002.mcap"));
    assert_eq!(summary.counts["/rtdrive/controller/state"], n);

    let mut states = Vec::new();
    for (i, f) in summary.files.iter().enumerate() {
        let len = std::fs::metadata(&f.path).unwrap().len();
        assert_eq!(len, f.bytes);
        if i + 1 < summary.files.len() {
            // Over the cap by at most a chunk (compressed) plus the summary section.
            assert!((64 * 1024..88 * 1024).contains(&len), "{len}");
        }
        let back = read_file(&f.path).unwrap();
        assert!(back.truncated.is_none(), "{:?}", f.path);
        assert_eq!(
            back.attachments.len(),
            1,
            "every file carries the run's files"
        );
        assert_eq!(
            back.metadata("rtdrive.run").unwrap()["file_index"],
            i.to_string()
        );
        assert_eq!(back.counts, f.counts);
        states.extend(back.of(Topic::State).map(|m| {
            let Record::State(s) = &m.record else {
                unreachable!()
            };
            s.seq
        }));
    }
    assert_eq!(
        states,
        (0..n).collect::<Vec<_>>(),
        "nothing lost or repeated"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn rotated_paths_are_numbered() {
    use std::path::Path;
    assert_eq!(
        rotated_path(Path::new("/d/run.mcap"), 0),
        Path::new("/d/run.mcap")
    );
    assert_eq!(
        rotated_path(Path::new("/d/run.mcap"), 1),
        Path::new("/d/run-001.mcap")
    );
    assert_eq!(rotated_path(Path::new("run"), 12), Path::new("run-012"));
}

#[test]
fn a_file_that_is_not_mcap_is_an_error() {
    let err = read_bytes(b"not an mcap file at all").unwrap_err();
    assert!(matches!(err, ReadError::NotMcap(_)), "{err}");
    assert!(err.to_string().starts_with("not an MCAP recording"));
}

#[test]
fn a_dropped_recorder_still_leaves_a_complete_file() {
    let dir = temp_dir("drop");
    let path = dir.join("run.mcap");
    {
        let mut rec =
            Recorder::create(&path, RecorderOptions::default(), RunInfo::new("test")).unwrap();
        for r in one_of_each(1) {
            rec.write(&r).unwrap();
        }
    }
    let back = read_file(&path).unwrap();
    assert!(back.truncated.is_none());
    assert_eq!(back.messages.len(), Topic::ALL.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn retention_keeps_the_family_under_its_total_cap_and_touches_nothing_else() {
    let dir = temp_dir("retain");
    // Earlier starts' recordings of the family (oldest first), and files that are not its own.
    let old: Vec<_> = (0..3)
        .map(|i| dir.join(format!("controller-100{i}.mcap")))
        .collect();
    let strangers = [
        dir.join("plant-1000.mcap"),
        dir.join("controller-notes.mcap"),
        dir.join("controller.txt"),
        dir.join("controllers-1.mcap"),
    ];
    for (i, p) in old.iter().chain(&strangers).enumerate() {
        std::fs::write(p, vec![0u8; 60 * 1024]).unwrap();
        // Distinct modification times, in creation order.
        let t =
            std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000 + i as u64);
        std::fs::File::options()
            .write(true)
            .open(p)
            .unwrap()
            .set_modified(t)
            .unwrap();
    }
    let cap = 256 * 1024;
    let options = RecorderOptions {
        chunk_size: 8 * 1024,
        max_file_bytes: Some(64 * 1024),
        retention: Some(Retention {
            max_total_bytes: cap,
            family: "controller".into(),
        }),
        ..Default::default()
    };
    let path = dir.join("controller-2000.mcap");
    let mut rec = Recorder::create(&path, options, RunInfo::new("controller")).unwrap();
    // At the start: 3 × 60 KiB + one full file (64 KiB) fit under 256 KiB; nothing deleted.
    assert!(rec.newly_pruned().is_empty());
    for k in 0..20_000u64 {
        for r in cycle(k, 1_000_000 * k) {
            rec.write(&r).unwrap();
        }
    }
    let summary = rec.finish().unwrap();
    assert!(summary.files.len() >= 4, "{} files", summary.files.len());
    // The oldest went first: the earlier starts', then this run's own first files.
    assert!(summary.pruned.len() >= 3, "{:?}", summary.pruned);
    assert_eq!(summary.pruned[..3], old[..]);
    let family: u64 = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| {
            let n = e.file_name().into_string().unwrap();
            n.starts_with("controller-2000") || n.starts_with("controller-100")
        })
        .map(|e| e.metadata().unwrap().len())
        .sum();
    // A file exceeds its cap by at most a chunk and its summary (see the rotation test).
    assert!(family <= cap + 24 * 1024, "{family} bytes on disk");
    for p in summary.files.iter().map(|f| &f.path) {
        assert_eq!(p.exists(), !summary.pruned.contains(p), "{}", p.display());
    }
    for p in &strangers {
        assert!(p.exists(), "{} was deleted", p.display());
    }
    // The newest file is complete.
    let last = &summary.files.last().unwrap().path;
    assert!(read_file(last).unwrap().truncated.is_none());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn retention_family_members_are_the_numbered_recordings_only() {
    let r = Retention {
        max_total_bytes: 1,
        family: "plant".into(),
    };
    for yes in [
        "plant.mcap",
        "plant-1765950000.mcap",
        "plant-1765950000-002.mcap",
    ] {
        assert!(r.is_member(yes), "{yes}");
    }
    for no in [
        "plant-.mcap",
        "plant-x.mcap",
        "plants-1.mcap",
        "plant-1.mcap.tmp",
        "controller-1.mcap",
        "plant-1.txt",
    ] {
        assert!(!r.is_member(no), "{no}");
    }
}

/// The streaming read hands out exactly what the whole-file read holds, in the same order, and
/// stops where its callback says.
#[test]
fn a_streamed_read_yields_what_the_whole_file_read_holds_and_stops_on_request() {
    let dir = temp_dir("stream");
    let path = dir.join("run.mcap");
    let options = RecorderOptions {
        chunk_size: 4 * 1024,
        ..Default::default()
    };
    let info = RunInfo::new("test").attach_toml("scenario.toml", "rate_hz = 1000\n");
    let mut rec = Recorder::create(&path, options, info).unwrap();
    for k in 0..2_000 {
        for r in cycle(k, 1_000_000 + k * 1_000_000) {
            rec.write(&r).unwrap();
        }
    }
    rec.finish().unwrap();

    let whole = read_file(&path).unwrap();
    let (mut messages, mut attachments, mut metadata) = (Vec::new(), Vec::new(), Vec::new());
    let summary = stream_file(&path, |item| {
        match item {
            Streamed::Message(m) => messages.push(m),
            Streamed::Attachment(a) => attachments.push(a),
            Streamed::Metadata(name, m) => metadata.push((name, m)),
        }
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(messages.len(), 6_000);
    assert_eq!(messages, whole.messages);
    assert_eq!(attachments, whole.attachments);
    assert_eq!(metadata, whole.metadata);
    assert_eq!(summary.counts, whole.counts);
    assert!(summary.truncated.is_none() && !summary.stopped);

    let mut seen = 0;
    let stopped = stream_file(&path, |item| {
        if matches!(item, Streamed::Message(_)) {
            seen += 1;
            if seen == 10 {
                return std::ops::ControlFlow::Break(());
            }
        }
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(seen, 10);
    assert!(stopped.stopped);
}
