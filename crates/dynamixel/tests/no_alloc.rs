//! After `start`, `apply`, `advance` and `sample` allocate nothing (the real-time rule of the
//! backend contract), measured with the workspace's counting allocator on this thread.

use rtdrive_control::{PlantInput, RobotParams};
use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
use rtdrive_dynamixel::plant_api::backend::{Period, PlantBackend, StartContext};
use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
use rtdrive_rt::alloc_counter::{count_allocations, CountingAllocator};

#[global_allocator]
static ALLOC: CountingAllocator = CountingAllocator::new();

const ROBOT: RobotParams = RobotParams {
    wheel_radius: 0.033,
    axle_length: 0.16,
    mass: 1.5,
    inertia: 0.01,
};

#[test]
fn steady_state_calls_make_no_allocation() {
    assert!(CountingAllocator::is_installed());
    let emu = Emulator::spawn(EmulatorConfig::new(ROBOT)).unwrap();
    for (law, input) in [
        (
            Law::Speed,
            PlantInput::WheelSpeeds {
                right: 2.0,
                left: 1.0,
            },
        ),
        (
            Law::Torque,
            PlantInput::WheelTorques {
                right: 0.02,
                left: 0.01,
            },
        ),
    ] {
        emu.reset();
        let mut c = DynamixelConfig::new(emu.path(), ROBOT.wheel_radius, ROBOT.axle_length);
        c.reply_timeout_us = 20_000;
        c.fast_sync_read = law == Law::Speed; // both read paths
        c.pose_source = "localiser".into();
        let mut b = DynamixelBackend::new(c, law);
        // The pose input's bridge end, fed here: judging and taking fixes allocates nothing.
        let cell = std::sync::Arc::new(rtdrive_dynamixel::pose::PoseCell::default());
        let counters = std::sync::Arc::new(rtdrive_dynamixel::pose::PoseCounters::default());
        b.set_pose_input(cell.clone(), counters.clone());
        let period = Period::from_rate(500.0);
        b.start(&StartContext {
            period,
            realtime: false,
            torque_off: false,
        })
        .unwrap();
        let mut ok = 0;
        let n = count_allocations(|| {
            for k in 0..200 {
                if k % 50 == 0 {
                    b.apply(&input.zero_like()).unwrap();
                }
                if k % 10 == 0 {
                    // Alternately taken and refused (10 m away: a jump).
                    let now = rtdrive_dynamixel::serial::monotonic_ns();
                    cell.publish(
                        &rtdrive_ipc::PoseSample {
                            seq: k,
                            t_measured_ns: now,
                            x: if k % 20 == 0 { 0.0 } else { 10.0 },
                            flags: rtdrive_ipc::PoseSample::VALID,
                            ..Default::default()
                        },
                        false,
                    );
                }
                b.apply(&input).unwrap();
                b.advance(period).unwrap();
                if b.sample().unwrap().validity.pose {
                    ok += 1;
                }
            }
        });
        assert_eq!(n, 0, "{law:?}: {n} allocations in 200 periods");
        assert!(ok > 150, "{law:?}: only {ok} valid samples");
        assert!(b.bus_stats().last_round_trip_ns > 0);
        assert!(b.bus_stats().checks >= 40, "{:?}", b.bus_stats());
        let pc = counters.snapshot();
        assert!(pc.accepted >= 5 && pc.jumps >= 5, "{pc:?}");
    }
}
