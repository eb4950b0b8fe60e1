//! A pose that cannot steer: the bridge on the wire-level emulator with its pose input as the
//! plant daemon runs it ([`PoseInput`]: a thread of its own, one source, a bounded rate), and
//! real iceoryx2 publishers — the emulator's true pose as the source, a second publisher
//! flooding at ~10 kHz, and a localiser publishing crafted fixes.

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig, PoseFeed};
use rtdrive_dynamixel::plant_api::backend::{Period, PlantBackend, StartContext};
use rtdrive_dynamixel::pose::{PoseCounts, PoseInput, ReceiverConfig};
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
use rtdrive_ipc::{PosePublisher, PoseSample};
use rtdrive_testkit::host::retry_if_disturbed;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn ctx() -> StartContext {
    StartContext {
        period: Period::from_rate(500.0),
        realtime: false,
        torque_off: false,
    }
}

fn config(emu: &Emulator, source: &str) -> DynamixelConfig {
    let mut c = DynamixelConfig::new(emu.path(), ROBOT.wheel_radius, ROBOT.axle_length);
    c.reply_timeout_us = 20_000;
    c.pose_source = source.into();
    c.workspace_position_max = Some(100.0);
    c
}

fn input(ipc: &rtdrive_ipc::IpcConfig, c: &DynamixelConfig) -> PoseInput {
    PoseInput::spawn(
        ipc,
        "pose-test-plant",
        ReceiverConfig {
            source: c.pose_source.clone(),
            max_rate_hz: c.pose_max_rate_hz,
        },
        |line| println!("{line}"),
    )
    .unwrap()
}

/// `n` periods of at least 2 ms, driving `wheels`; the largest distance from the emulator's
/// truth and how many were external.
fn run(b: &mut DynamixelBackend, emu: &Emulator, n: usize, wheels: [f64; 2]) -> (f64, usize) {
    let (mut worst, mut external) = (0.0f64, 0);
    for _ in 0..n {
        std::thread::sleep(Duration::from_millis(2));
        b.apply(&PlantInput::WheelSpeeds {
            right: wheels[0],
            left: wheels[1],
        })
        .unwrap();
        b.advance(Period::from_rate(500.0)).unwrap();
        let s = b.sample().unwrap();
        let t = emu.state();
        worst = worst.max((s.state.x - t.x).hypot(s.state.y - t.y));
        external += usize::from(s.pose_external);
    }
    (worst, external)
}

/// A publisher of a node named `name` on the pose service, sending `pose(k)` stamped now until
/// stopped, every `every` (0: as fast as it can, with a yield): returns how many it sent.
fn flood(
    ipc: rtdrive_ipc::IpcConfig,
    name: &'static str,
    every: Duration,
    stop: Arc<AtomicBool>,
    pose: fn(u64) -> (f64, f64, f64),
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let node = rtdrive_ipc::open_node(&ipc, name).unwrap();
        let publisher = PosePublisher::builder(&node, &ipc)
            .notifier(false)
            .create()
            .unwrap();
        let mut k = 0u64;
        while !stop.load(Ordering::Relaxed) {
            k += 1;
            let (x, y, theta) = pose(k);
            let _ = publisher.publish(&PoseSample {
                seq: k,
                t_measured_ns: rtdrive_dynamixel::serial::monotonic_ns(),
                x,
                y,
                theta,
                flags: PoseSample::VALID,
                ..Default::default()
            });
            if every.is_zero() {
                std::thread::yield_now();
            } else {
                std::thread::sleep(every);
            }
        }
        k
    })
}

#[test]
fn a_second_publisher_flooding_the_pose_service_is_counted_and_never_moves_the_pose() {
    let _serial = serial();
    retry_if_disturbed(
        "a_second_publisher_flooding_the_pose_service_is_counted_and_never_moves_the_pose",
        || {
            let ipc = rtdrive_testkit::IsolatedIpc::new("pose-foreign");
            let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
            let c = config(&emu, "rtdrive-dxl-emu");
            let mut feed = PoseFeed::new(ipc.config.clone());
            feed.rate_hz = 100.0;
            let feed = emu.publish_pose(feed).unwrap();
            // A second publisher, 5 m away from the truth, as fast as it can.
            let stop = Arc::new(AtomicBool::new(false));
            let intruder = flood(
                ipc.config.clone(),
                "intruder",
                Duration::ZERO,
                stop.clone(),
                |_| (5.0, -5.0, 1.0),
            );
            std::thread::sleep(Duration::from_millis(100));
            let pose_in = input(&ipc.config, &c);
            let mut b = DynamixelBackend::new(c, Law::Speed);
            b.set_pose_input(pose_in.cell.clone(), pose_in.counters.clone());
            b.start(&ctx()).unwrap();
            let t0 = std::time::Instant::now();
            let (worst, external) = run(&mut b, &emu, 500, [3.0, 2.0]);
            let secs = t0.elapsed().as_secs_f64();
            stop.store(true, Ordering::Relaxed);
            let sent = intruder.join().unwrap();
            let fixes = feed.stop().unwrap();
            b.shutdown();
            let c: PoseCounts = pose_in.stop();
            println!(
                "foreign flood: {sent} sent ({:.0}/s), source {fixes} fixes; {c:?}; pose error \
                 {worst:.2e} m, {external}/500 external",
                sent as f64 / secs
            );
            assert!(
                sent as f64 / secs > 2_000.0,
                "the flood was no flood: {sent} in {secs} s"
            );
            assert!(c.foreign > 1000, "{c:?}");
            // Received or overwritten unread, the flood is counted.
            assert!(
                (c.foreign + c.overwritten) * 10 >= sent * 9,
                "{sent} sent: {c:?}"
            );
            assert!(worst < 2e-3, "the pose moved {worst} m from the truth");
            assert!(
                external >= 450,
                "{external} of 500 external: the source got through"
            );
            // Nothing of the intruder reached the bridge's judge.
            assert_eq!((c.jumps, c.outside, c.future), (0, 0, 0), "{c:?}");
            assert!(c.accepted >= fixes / 2, "{c:?}");
        },
    );
}

#[test]
fn the_source_flooding_is_taken_at_most_at_its_rate_the_newest_winning() {
    let _serial = serial();
    retry_if_disturbed(
        "the_source_flooding_is_taken_at_most_at_its_rate_the_newest_winning",
        || {
            let ipc = rtdrive_testkit::IsolatedIpc::new("pose-rate");
            let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
            let mut c = config(&emu, "localiser");
            c.pose_max_rate_hz = 100.0;
            let stop = Arc::new(AtomicBool::new(false));
            // The source itself at ~10 kHz, each fix where the robot stands (at rest).
            let source = flood(
                ipc.config.clone(),
                "localiser",
                Duration::from_micros(100),
                stop.clone(),
                |_| (0.0, 0.0, 0.0),
            );
            std::thread::sleep(Duration::from_millis(50));
            let pose_in = input(&ipc.config, &c);
            let mut b = DynamixelBackend::new(c, Law::Speed);
            b.set_pose_input(pose_in.cell.clone(), pose_in.counters.clone());
            b.start(&ctx()).unwrap();
            let t0 = std::time::Instant::now();
            let (worst, _) = run(&mut b, &emu, 500, [0.0, 0.0]);
            let secs = t0.elapsed().as_secs_f64();
            stop.store(true, Ordering::Relaxed);
            let sent = source.join().unwrap();
            b.shutdown();
            let c = pose_in.stop();
            println!(
                "source flood: {sent} sent in {secs:.2} s ({:.0}/s) at pose_max_rate_hz 100: {c:?}",
                sent as f64 / secs
            );
            assert!(sent as f64 / secs > 2_000.0, "the flood was no flood");
            // At most one handed per wake-up (100 Hz, with the start's and slack).
            assert!(
                (c.handed as f64) <= 100.0 * secs * 1.2 + 5.0,
                "{} handed in {secs} s",
                c.handed
            );
            // The rest of the flood is accounted for: superseded, or overwritten unread.
            assert!(
                (c.handed + c.superseded + c.overwritten) * 10 >= sent * 9,
                "{sent} sent: {c:?}"
            );
            assert!(c.superseded + c.overwritten > 10 * c.handed, "{c:?}");
            assert!(c.accepted > 0 && worst < 1e-3, "{c:?}, {worst}");
        },
    );
}

/// What the crafted localiser publishes, by its sequence number: the robot stands at the
/// origin; fixes of the truth, then one stamped a second ahead, one 10 m off, one at 1e300,
/// then fixes 1 m off in agreement.
static CRAFTED: AtomicU64 = AtomicU64::new(0);

#[test]
fn future_jumping_and_out_of_workspace_fixes_are_refused_and_agreeing_ones_relocalise() {
    let _serial = serial();
    let ipc = rtdrive_testkit::IsolatedIpc::new("pose-crafted");
    let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
    let c = config(&emu, "localiser");
    let fixes = c.pose_relocalize_fixes as u64;
    let pose_in = input(&ipc.config, &c);
    let mut b = DynamixelBackend::new(c, Law::Speed);
    b.set_pose_input(pose_in.cell.clone(), pose_in.counters.clone());
    b.start(&ctx()).unwrap();
    let node = rtdrive_ipc::open_node(&ipc.config, "localiser").unwrap();
    let publisher = PosePublisher::builder(&node, &ipc.config)
        .notifier(false)
        .create()
        .unwrap();
    let publish = |x: f64, y: f64, ahead_ns: u64| {
        let k = CRAFTED.fetch_add(1, Ordering::Relaxed) + 1;
        publisher
            .publish(&PoseSample {
                seq: k,
                t_measured_ns: rtdrive_dynamixel::serial::monotonic_ns() + ahead_ns,
                x,
                y,
                theta: 0.0,
                flags: PoseSample::VALID,
                ..Default::default()
            })
            .unwrap();
    };
    // Each fix gets 10 periods (20 ms): the receiver wakes at 400 Hz.
    let step = |b: &mut DynamixelBackend| {
        run(b, &emu, 10, [0.0, 0.0]);
        b.sample().unwrap().state
    };
    publish(0.0, 0.0, 0);
    let s = step(&mut b);
    assert!(s.x.abs() < 1e-3, "{s:?}");
    publish(0.0, 0.5, 1_000_000_000);
    let s0 = step(&mut b);
    publish(10.0, 0.0, 0);
    let s1 = step(&mut b);
    publish(1e300, 0.0, 0);
    let s2 = step(&mut b);
    publish(10.0, 0.0, 0);
    let s3 = step(&mut b);
    for s in [s0, s1, s2, s3] {
        assert!(
            s.x.abs() < 1e-3 && s.y.abs() < 1e-3,
            "a refused fix moved the pose: {s:?}"
        );
    }
    // Fixes 1 m off that agree: refused until the last of `fixes` re-localises.
    let mut moved_at = None;
    for k in 1..=fixes {
        publish(1.0, 0.0, 0);
        let s = step(&mut b);
        if (s.x - 1.0).abs() < 1e-3 && moved_at.is_none() {
            moved_at = Some(k);
        }
    }
    b.shutdown();
    let counts = pose_in.stop();
    println!("crafted fixes: {counts:?}, re-localised at fix {moved_at:?}");
    assert_eq!(moved_at, Some(fixes), "{counts:?}");
    assert_eq!(counts.relocalizations, 1, "{counts:?}");
    assert_eq!(counts.outside, 1, "{counts:?}");
    assert_eq!(counts.future, 1, "{counts:?}");
    // The 10 m fixes and the first fixes-1 of the agreeing ones.
    assert!(counts.jumps >= 2 + fixes - 1, "{counts:?}");
}
