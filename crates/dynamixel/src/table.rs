//! The X-series control table (the addresses the bridge uses) and unit conversions.
//!
//! # Overview
//!
//! A DYNAMIXEL is configured and commanded by reading and writing its *control table*, a byte
//! array with little-endian fields. Addresses below 64 are EEPROM (writable only with Torque
//! Enable = 0); the rest is RAM. The values below are those of the XM430-W350 and XM540-W270
//! (identical layout across the X series); [`Units`] converts between register counts and SI.
//!
//! # Why constants and not a table file
//!
//! The bridge touches a dozen fields; naming them as constants keeps every transaction readable
//! and lets the emulator share the exact same layout, so a wrong address fails a test instead of
//! a robot.

use std::f64::consts::PI;

/// A field: address and size in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    /// Address.
    pub addr: u16,
    /// Size, bytes.
    pub len: u16,
}

const fn f(addr: u16, len: u16) -> Field {
    Field { addr, len }
}

/// Model Number (EEPROM, read-only).
pub const MODEL_NUMBER: Field = f(0, 2);
/// Firmware Version (EEPROM, read-only).
pub const FIRMWARE_VERSION: Field = f(6, 1);
/// ID.
pub const ID: Field = f(7, 1);
/// Baud Rate (register code, see [`baud_code`]).
pub const BAUD_RATE: Field = f(8, 1);
/// Return Delay Time, 2 µs units (default 250 = 500 µs).
pub const RETURN_DELAY_TIME: Field = f(9, 1);
/// Operating Mode ([`mode`]).
pub const OPERATING_MODE: Field = f(11, 1);
/// Current Limit, current units.
pub const CURRENT_LIMIT: Field = f(38, 2);
/// Velocity Limit, velocity units.
pub const VELOCITY_LIMIT: Field = f(44, 4);
/// Torque Enable (first RAM field).
pub const TORQUE_ENABLE: Field = f(64, 1);
/// Hardware Error Status ([`hw_error`] bits).
pub const HARDWARE_ERROR_STATUS: Field = f(70, 1);
/// Bus Watchdog, 20 ms units; 0 off, 1..=127 armed, −1 (0xFF) tripped.
pub const BUS_WATCHDOG: Field = f(98, 1);
/// Goal Current, signed current units.
pub const GOAL_CURRENT: Field = f(102, 2);
/// Goal Velocity, signed velocity units.
pub const GOAL_VELOCITY: Field = f(104, 4);
/// Present Current, signed current units.
pub const PRESENT_CURRENT: Field = f(126, 2);
/// Present Velocity, signed velocity units.
pub const PRESENT_VELOCITY: Field = f(128, 4);
/// Present Position, signed ticks (multi-turn in velocity/current mode; wraps at 32 bits).
pub const PRESENT_POSITION: Field = f(132, 4);
/// The block the bridge reads each period: Present Current, Velocity, Position (10 bytes).
pub const PRESENT_BLOCK: Field = f(126, 10);
/// Size of the emulated table.
pub const TABLE_SIZE: usize = 147;
/// First RAM address.
pub const RAM_START: u16 = 64;

/// Bus Watchdog value once tripped (−1).
pub const WATCHDOG_TRIPPED: u8 = 0xFF;
/// Bus Watchdog unit.
pub const WATCHDOG_UNIT_MS: u32 = 20;

/// Operating Mode values.
pub mod mode {
    /// Current (torque) control.
    pub const CURRENT: u8 = 0;
    /// Velocity control.
    pub const VELOCITY: u8 = 1;
    /// Position control (factory default).
    pub const POSITION: u8 = 3;
}

/// Hardware Error Status bits.
pub mod hw_error {
    /// Input voltage out of range.
    pub const INPUT_VOLTAGE: u8 = 0x01;
    /// Overheating.
    pub const OVERHEATING: u8 = 0x04;
    /// Motor encoder.
    pub const MOTOR_ENCODER: u8 = 0x08;
    /// Electrical shock.
    pub const ELECTRICAL_SHOCK: u8 = 0x10;
    /// Overload (persistent load above the maximum).
    pub const OVERLOAD: u8 = 0x20;
}

/// The name of the most serious bit set in a Hardware Error Status value.
pub fn hw_error_name(bits: u8) -> &'static str {
    if bits & hw_error::OVERLOAD != 0 {
        "overload"
    } else if bits & hw_error::ELECTRICAL_SHOCK != 0 {
        "electrical shock"
    } else if bits & hw_error::MOTOR_ENCODER != 0 {
        "motor encoder"
    } else if bits & hw_error::OVERHEATING != 0 {
        "overheating"
    } else if bits & hw_error::INPUT_VOLTAGE != 0 {
        "input voltage"
    } else {
        "unknown"
    }
}

/// Model numbers.
pub mod model {
    /// XM430-W350.
    pub const XM430_W350: u16 = 1020;
    /// XM540-W270.
    pub const XM540_W270: u16 = 1120;
}

/// The Baud Rate register code of a rate, if the X series has one.
pub fn baud_code(baud: u32) -> Option<u8> {
    Some(match baud {
        9_600 => 0,
        57_600 => 1,
        115_200 => 2,
        1_000_000 => 3,
        2_000_000 => 4,
        3_000_000 => 5,
        4_000_000 => 6,
        4_500_000 => 7,
        _ => return None,
    })
}

/// The rate of a Baud Rate register code.
pub fn baud_of_code(code: u8) -> Option<u32> {
    [
        9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
    ]
    .get(code as usize)
    .copied()
}

/// Register units of one servo model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    /// One current unit, mA (2.69 for XM430/XM540).
    pub current_unit_ma: f64,
    /// Torque constant, N·m/A at the output shaft (XM430-W350 ≈ 1.78, from 4.1 N·m / 2.3 A).
    pub torque_constant: f64,
    /// One velocity unit, rpm (0.229).
    pub velocity_unit_rpm: f64,
    /// Encoder ticks per output revolution (4096).
    pub ticks_per_rev: f64,
}

impl Units {
    /// XM430-W350 at 12 V.
    pub const XM430_W350: Units = Units {
        current_unit_ma: 2.69,
        torque_constant: 1.78,
        velocity_unit_rpm: 0.229,
        ticks_per_rev: 4096.0,
    };

    /// XM540-W270 at 12 V (10.6 N·m stall at 4.4 A).
    pub const XM540_W270: Units = Units {
        current_unit_ma: 2.69,
        torque_constant: 2.41,
        velocity_unit_rpm: 0.229,
        ticks_per_rev: 4096.0,
    };

    /// Amperes of a current register value.
    pub fn current_a(&self, units: i16) -> f64 {
        units as f64 * self.current_unit_ma * 1e-3
    }

    /// Current in register steps for `amps`, unrounded.
    pub fn current_steps(&self, amps: f64) -> f64 {
        amps / (self.current_unit_ma * 1e-3)
    }

    /// Velocity in register steps for `rad_s`, unrounded.
    pub fn velocity_steps(&self, rad_s: f64) -> f64 {
        rad_s * 60.0 / (2.0 * PI * self.velocity_unit_rpm)
    }

    /// Current register value (rounded, saturated at ±`limit`) for `amps`.
    pub fn current_units(&self, amps: f64, limit: u16) -> i16 {
        let u = self.current_steps(amps).round();
        u.clamp(-(limit as f64), limit as f64) as i16
    }

    /// Torque of a current register value, N·m.
    pub fn torque(&self, units: i16) -> f64 {
        self.current_a(units) * self.torque_constant
    }

    /// rad/s of a velocity register value.
    pub fn velocity_rad_s(&self, units: i32) -> f64 {
        units as f64 * self.velocity_unit_rpm * 2.0 * PI / 60.0
    }

    /// Velocity register value (rounded, saturated at ±`limit`) for `rad_s`.
    pub fn velocity_units(&self, rad_s: f64, limit: u32) -> i32 {
        let u = self.velocity_steps(rad_s).round();
        u.clamp(-(limit as f64), limit as f64) as i32
    }

    /// Radians of a tick count.
    pub fn angle_rad(&self, ticks: i64) -> f64 {
        ticks as f64 * 2.0 * PI / self.ticks_per_rev
    }

    /// Ticks of an angle (rounded).
    pub fn ticks(&self, rad: f64) -> i64 {
        (rad * self.ticks_per_rev / (2.0 * PI)).round() as i64
    }
}

/// The signed change from `prev` to `now` of a 32-bit position that wraps (valid while the
/// wheel turns less than 2³¹ ticks between two readings).
pub fn position_delta(prev: i32, now: i32) -> i32 {
    now.wrapping_sub(prev)
}

/// A goal rounded to register steps with error feedback: the rounding error of each goal is
/// carried into the next, so that over a few periods the goals average the commanded `steps`
/// instead of the nearest step.
///
/// Why: one Goal Current step of an XM430 is 2.69 mA, 4.8 mN·m at the shaft, and a small
/// robot's steady wheel torques are a few steps; plain rounding then biases every period the
/// same way (the bridge's tracking on the emulator ended 2.8× farther from the reference than the
/// simulator's, and matched it with steps ten times finer). The wheels integrate the torque over
/// milliseconds to seconds, so at 1 kHz they see the average. Zero (a safe stop) is exactly
/// zero and clears the carried error; so does a goal clamped at ±`limit` (no wind-up).
pub fn round_with_feedback(steps: f64, limit: f64, carried: &mut f64) -> i32 {
    if steps == 0.0 {
        *carried = 0.0;
        return 0;
    }
    let wanted = steps + *carried;
    let goal = wanted.round();
    if goal.abs() > limit {
        *carried = 0.0;
        return goal.clamp(-limit, limit) as i32;
    }
    *carried = wanted - goal;
    goal as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goals_rounded_with_feedback_average_the_commanded_steps() {
        // 2.4 steps: plain rounding gives 2 every period (a 17 % bias); with the error carried,
        // 10 periods sum to 24 and no goal is more than one step from 2.4.
        let mut carried = 0.0;
        let goals: Vec<i32> = (0..10)
            .map(|_| round_with_feedback(2.4, 100.0, &mut carried))
            .collect();
        assert_eq!(goals.iter().sum::<i32>(), 24, "{goals:?}");
        assert!(goals.iter().all(|g| (2..=3).contains(g)), "{goals:?}");
        let mut carried = 0.0;
        let sum: i32 = (0..1000)
            .map(|_| round_with_feedback(-0.37, 100.0, &mut carried))
            .sum();
        assert_eq!(sum, -370);
    }

    #[test]
    fn a_zero_goal_is_zero_and_a_clamped_one_carries_nothing() {
        let mut carried = 0.0;
        round_with_feedback(0.4, 100.0, &mut carried);
        assert_eq!(carried, 0.4);
        assert_eq!(round_with_feedback(0.0, 100.0, &mut carried), 0);
        assert_eq!(carried, 0.0);
        assert_eq!(round_with_feedback(250.7, 100.0, &mut carried), 100);
        assert_eq!(carried, 0.0);
        assert_eq!(round_with_feedback(-250.7, 100.0, &mut carried), -100);
        assert_eq!(round_with_feedback(1.2, 100.0, &mut carried), 1);
    }

    #[test]
    fn unit_round_trips() {
        let u = Units::XM430_W350;
        assert_eq!(u.current_units(1.0, 1193), 372);
        assert!((u.current_a(372) - 1.00068).abs() < 1e-9);
        assert_eq!(u.current_units(10.0, 1193), 1193);
        assert_eq!(u.current_units(-10.0, 1193), -1193);
        // 0.229 rpm = 0.023981 rad/s.
        assert!((u.velocity_rad_s(1) - 0.229 * 2.0 * PI / 60.0).abs() < 1e-15);
        assert_eq!(u.velocity_units(u.velocity_rad_s(200), 1000), 200);
        assert_eq!(u.velocity_units(100.0, 200), 200);
        assert_eq!(u.ticks(2.0 * PI), 4096);
        assert!((u.angle_rad(2048) - PI).abs() < 1e-15);
    }

    #[test]
    fn position_wraps_at_32_bits() {
        assert_eq!(position_delta(i32::MAX - 5, i32::MIN + 4), 10);
        assert_eq!(position_delta(i32::MIN + 4, i32::MAX - 5), -10);
        assert_eq!(position_delta(100, 40), -60);
    }

    #[test]
    fn baud_codes() {
        for b in [
            57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
        ] {
            assert_eq!(baud_of_code(baud_code(b).unwrap()), Some(b));
        }
        assert_eq!(baud_code(12345), None);
        assert_eq!(hw_error_name(hw_error::OVERLOAD | 1), "overload");
    }

    #[test]
    fn fields_do_not_overlap_in_the_present_block() {
        assert_eq!(PRESENT_BLOCK.addr, PRESENT_CURRENT.addr);
        assert_eq!(
            PRESENT_CURRENT.len + PRESENT_VELOCITY.len + PRESENT_POSITION.len,
            PRESENT_BLOCK.len
        );
        assert_eq!(
            PRESENT_POSITION.addr + 4,
            PRESENT_BLOCK.addr + PRESENT_BLOCK.len
        );
        assert!((PRESENT_BLOCK.addr + PRESENT_BLOCK.len) as usize <= TABLE_SIZE);
    }
}
