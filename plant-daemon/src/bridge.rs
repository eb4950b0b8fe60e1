//! `[plant] backend = "dynamixel"`: the service file's `[plant.dynamixel]` table turned into the
//! bridge's [`DynamixelConfig`], and the external pose input of the bridge.
//!
//! The nominal geometry (odometry, force/moment split) is `[plant.dynamixel] wheel_radius` /
//! `axle_length` when given, else the scenario's `[estimate]`, else its `[robot]`. Odometry
//! starts from the first external pose when a fresh one is there, else from `start_pose`; never
//! from the scenario's `[initial]`, which a real robot does not know.

use rtdrive_config::service::{DynamixelMode, DynamixelSettings};
use rtdrive_config::ConfigError;
use rtdrive_dynamixel::{DynamixelConfig, Law};
use rtdrive_edge::args::DaemonConfig;
use rtdrive_ipc::{IpcConfig, IpcNode, PoseSubscriber, Subscriber};

use crate::app::StartError;

/// The bridge's configuration, its law (mode), and whether to read the pose service.
pub fn dynamixel_config(cfg: &DaemonConfig) -> Result<(DynamixelConfig, Law, bool), ConfigError> {
    let d: DynamixelSettings =
        cfg.service
            .plant
            .dynamixel
            .clone()
            .ok_or_else(|| ConfigError::Key {
                file: "<service>".into(),
                key: "plant.dynamixel".into(),
                problem: "backend = \"dynamixel\" needs a [plant.dynamixel] table".into(),
            })?;
    let (c, law, pose) = convert(&d, cfg);
    check_bus_budget(&c, law, cfg.scenario.setup.rate_hz)?;
    Ok((c, law, pose))
}

/// The share of each period the bus may be busy: the rest is for the controller's answer, the
/// USB adapter's latency and the host's wake-ups.
const BUS_BUDGET: f64 = 0.5;

/// Refuses a baud rate too slow for one transaction per period at `rate_hz`: such a bus would
/// overrun every period (the loop skipping ticks), which no later setting recovers.
fn check_bus_budget(c: &DynamixelConfig, law: Law, rate_hz: f64) -> Result<(), ConfigError> {
    let bytes = c.period_bytes(law);
    let busy_s = rtdrive_dynamixel::serial::wire_time_ns(bytes, c.baud) as f64 * 1e-9;
    let period_s = 1.0 / rate_hz;
    if busy_s <= BUS_BUDGET * period_s {
        return Ok(());
    }
    let min_baud = (bytes as f64 * 10.0 / (BUS_BUDGET * period_s)).ceil();
    Err(ConfigError::Key {
        file: "<service>".into(),
        key: "plant.dynamixel.baud".into(),
        problem: format!(
            "{} baud is too slow for {rate_hz} Hz: the bus carries {bytes} bytes per period, \
             {:.0} µs of the {:.0} µs period (at most {:.0} % allowed); use at least {min_baud} \
             baud (set the servos' Baud Rate register to match) or a lower rate_hz",
            c.baud,
            busy_s * 1e6,
            period_s * 1e6,
            BUS_BUDGET * 100.0
        ),
    })
}

fn convert(d: &DynamixelSettings, cfg: &DaemonConfig) -> (DynamixelConfig, Law, bool) {
    let setup = &cfg.scenario.setup;
    let est = &cfg.scenario.scenario.estimate;
    let r = d
        .wheel_radius
        .or(est.wheel_radius)
        .unwrap_or(setup.robot.wheel_radius);
    let l = d
        .axle_length
        .or(est.axle_length)
        .unwrap_or(setup.robot.axle_length);
    let law = match d.mode {
        Some(DynamixelMode::Current) => Law::Torque,
        Some(DynamixelMode::Velocity) => Law::Speed,
        None => Law::of_model(setup.plant_model),
    };
    let mut c = DynamixelConfig::new(&d.port, r, l);
    c.baud = d.baud;
    c.right_id = d.right_id;
    c.left_id = d.left_id;
    c.right_sign = d.right_sign;
    c.left_sign = d.left_sign;
    c.current_unit_ma = d.current_unit_ma;
    c.torque_constant = d.torque_constant;
    c.velocity_unit_rpm = d.velocity_unit_rpm;
    c.ticks_per_rev = d.ticks_per_rev;
    c.max_torque = d.max_torque;
    c.max_speed = d.max_speed;
    c.reply_timeout_us = d.reply_timeout_us;
    c.bus_watchdog_ms = d.bus_watchdog_ms;
    c.max_missed_periods = d.max_missed_periods;
    c.fast_sync_read = d.fast_sync_read;
    c.zero_return_delay = d.zero_return_delay;
    c.start_pose = d.start_pose;
    c.pose_max_age_ms = d.pose_max_age_ms;
    (c, law, d.pose_max_age_ms > 0.0)
}

/// The bridge's subscriber of `rtdrive/<instance>/pose` (newest sample only; the history slot
/// gives a start pose published before the plant started).
pub fn pose_subscriber(node: &IpcNode, ipc: &IpcConfig) -> Result<PoseSubscriber, StartError> {
    Ok(Subscriber::builder(node, ipc).history(true).create()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_baud_too_slow_for_one_transaction_per_period_is_refused_naming_the_minimum() {
        let mut c = DynamixelConfig::new("/dev/null", 0.033, 0.287);
        // Current mode, Fast Sync Read: 2 × 20 + 16 + 36 bytes, 920 µs at 1 Mbps.
        assert_eq!(c.period_bytes(Law::Torque), 92);
        c.baud = 1_000_000;
        let err = check_bus_budget(&c, Law::Torque, 1000.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("plant.dynamixel.baud"), "{err}");
        assert!(err.contains("920 µs of the 1000 µs period"), "{err}");
        assert!(err.contains("use at least 1840000 baud"), "{err}");
        // The same bus at 500 Hz, and 4 Mbps at 1 kHz, fit.
        check_bus_budget(&c, Law::Torque, 500.0).unwrap();
        c.baud = 4_000_000;
        check_bus_budget(&c, Law::Torque, 1000.0).unwrap();
    }
}
