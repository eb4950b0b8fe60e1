//! # rtdrive-dynamixel
//!
//! A hardware bridge from the rtdrive plant loop to two DYNAMIXEL X-series servos (XM430-W350,
//! XM540-W270, …) driving the wheels of a differential-drive robot over Protocol 2.0, and a
//! wire-level emulator of those servos to test it without hardware.
//!
//! | module | role |
//! | --- | --- |
//! | [`protocol`] | Protocol 2.0 codec: CRC, stuffing, fixed-buffer encoding, incremental decoding |
//! | [`table`] | X-series control table addresses, unit conversions, 32-bit position wrap |
//! | [`serial`] | raw tty at any baud (termios2/BOTHER), reads against monotonic deadlines |
//! | [`emulator`] | two servos on a pty, moving a true [`rtdrive_control::Unicycle`], with faults |
//! | [`backend`] | [`DynamixelBackend`], the [`plant_api::backend::PlantBackend`] of the loop |
//! | [`odometry`] | the odometry anchor that carries the pose across a restart of the bridge |
//! | [`pose`] | the external pose: one source, a bounded rate, fixes refused that would steer |
//!
//! The binary `rtdrive-dxl-emu --scenario FILE` runs the emulator on its own and prints the pty
//! path to give the bridge as `port`.
//!
//! # Why
//!
//! The plant loop's contract (real-time safety, honest validity, `disable` that really cuts the torque, wheel angles for the controlled stop)
//! is easy to keep for a simulator and hard for a serial bus. Everything here is built for it: no
//! allocation after `start`, one bus transaction per period whose worst case is the reply
//! timeout, missed replies reported as invalid samples rather than guessed, and the servos' own
//! Bus Watchdog armed so that a dead host stops the robot. The same conformance suite the
//! simulator passes runs against this bridge and the emulator, over real bytes on a pty.
//!
//! # Bus timing
//!
//! One period's transaction is a Sync Write of both goals (`14 + 2·(1 + g)` bytes, `g` = 2 for
//! Goal Current, 4 for Goal Velocity) and a Fast Sync Read request of the 10-byte present block
//! (`16` bytes), answered by one status of `8 + 2·(10 + 4) − 2 + 2 = 36` bytes. With 10 bits per
//! byte on the wire, baud `B`, Return Delay Time `t_rd` and adapter latency `t_usb`:
//!
//! ```text
//! t_bus = 10 · (n_request + n_reply) / B + t_rd + t_usb
//! ```
//!
//! At 1 Mbps with `t_rd = 0` (set at start) and torque goals: `10 · (20 + 16 + 36) / 1e6 = 0.72 ms`;
//! at 4.5 Mbps, 0.16 ms. An FTDI adapter's default 16 ms latency timer swamps both, which is why
//! [`serial::latency_timer_warning`] exists. `tests/round_trip.rs` prints the measured round trip
//! against the emulator next to this formula.
//!
//! # Example
//!
//! ```
//! use rtdrive_control::{PlantInput, RobotParams};
//! use rtdrive_dynamixel::emulator::{Emulator, EmulatorConfig};
//! use rtdrive_dynamixel::plant_api::backend::{Period, PlantBackend, StartContext};
//! use rtdrive_dynamixel::{DynamixelBackend, DynamixelConfig, Law};
//!
//! let robot = RobotParams { wheel_radius: 0.033, axle_length: 0.16, mass: 1.5, inertia: 0.01 };
//! let emu = Emulator::spawn(EmulatorConfig::new(robot)).unwrap();
//! let mut config = DynamixelConfig::new(emu.path(), 0.033, 0.16);
//! config.reply_timeout_us = 20_000;
//! let mut bridge = DynamixelBackend::new(config, Law::Speed);
//! let period = Period::from_rate(500.0);
//! bridge.start(&StartContext { period, realtime: false, torque_off: false }).unwrap();
//! bridge.apply(&PlantInput::WheelSpeeds { right: 2.0, left: 2.0 }).unwrap();
//! for _ in 0..50 {
//!     bridge.advance(period).unwrap();
//! }
//! let s = bridge.sample().unwrap();
//! assert!(s.state.x > 0.0 && s.validity.pose);
//! bridge.shutdown();
//! assert_eq!(emu.register(0, rtdrive_dynamixel::table::TORQUE_ENABLE), 0);
//! ```

// Per-servo state lives in parallel `[_; 2]` arrays indexed by servo (0 right, 1 left); an index
// loop reads better than zipping four arrays.
#![allow(clippy::needless_range_loop)]

pub mod backend;
pub use backend::{DynamixelBackend, DynamixelConfig, Law};
pub mod emulator;
pub mod odometry;
pub mod pose;
pub mod protocol;
pub mod serial;
pub mod table;

/// The plant-loop API this crate implements and tests against (`rtdrive-loop`'s backend trait
/// and conformance suite), in one place.
pub mod plant_api {
    pub use rtdrive_loop::backend;
    pub use rtdrive_loop::conformance;
    pub use rtdrive_loop::stop;
}
