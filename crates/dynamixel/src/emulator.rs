//! A wire-level emulator of two X-series servos on a differential-drive robot, over a pty.
//!
//! # Overview
//!
//! [`Emulator::spawn`] opens a pseudo-terminal (`posix_openpt`, `grantpt`, `unlockpt`,
//! `ptsname_r`) and runs a thread on its master side that answers Protocol 2.0 exactly as two
//! servos on one bus would: Ping, Read, Write, Sync Read, Sync Write and Fast Sync Read against a
//! control table with the X-series addresses of [`crate::table`]. The bridge opens the slave path
//! ([`Emulator::path`]) as if it were `/dev/ttyUSB0`.
//!
//! The wheels move a real [`rtdrive_control::Unicycle`] (dynamic model) of the *true* robot,
//! integrated in wall-clock time in sub-steps of at most 0.25 ms, not one step per request:
//!
//! * **Current Control Mode (0):** torque = Goal Current · k_t, clamped to Current Limit (38).
//! * **Velocity Control Mode (1):** a velocity loop much faster than any control period: each
//!   sub-step asks the torque (inverse dynamics of the unicycle) that reaches Goal Velocity, then
//!   clamps it like any other torque.
//! * **Servo limits:** stall torque and a linear torque–speed curve up to the no-load speed
//!   (driving torque `≤ τ_stall · (1 − |w| / w_nl)`; braking torque up to `τ_stall`).
//! * **Friction and slope:** each wheel's gearbox resists with viscous and Coulomb friction
//!   ([`EmulatorConfig::friction`], XM430-sized by default: [`XM430_FRICTION`]), and the floor
//!   may be inclined ([`EmulatorConfig::slope`], flat by default). A robot without torque
//!   coasts to rest on the flat, and rolls down a slope steeper than its friction holds (5°
//!   for the 1.8 kg robot of `config/dynamixel-*.toml`). The velocity loop of Velocity Control
//!   Mode does not know either: like a real one it corrects what they do only after the fact.
//! * **Measurements:** Present Position is the wheel angle quantised to 1/4096 rev, multi-turn,
//!   wrapping at 32 bits (an initial offset can start it near the wrap); Present Velocity is
//!   rounded to 0.229 rpm, Present Current to 2.69 mA.
//! * **Bus Watchdog (98, 20 ms units):** armed (1..=127) with Torque Enable = 1, when no valid
//!   instruction packet arrives within it the servo stops (brakes to zero speed), the register
//!   becomes −1 (0xFF) and goal writes fail with a Data Range error until 0 is written, as the
//!   e-manual describes. Silence is judged by the bus thread only, after it has read what was
//!   waiting, and never across a gap in its own scheduling ([`HOST_STALL_NS`]: counted in
//!   [`EmuStats::host_stalls`]). The limit of that rule: a stall of the whole host, bridge and
//!   emulator alike, does not trip the emulated watchdog, where a real servo's would trip.
//! * **Timing:** each reply is written when it would have fully arrived on a real bus: request
//!   wire time (queued behind any request still on the wire) + Return Delay Time (9, 2 µs units) + reply wire time (10 bits per byte at the
//!   configured baud) + a configurable USB adapter latency. The bus thread runs `SCHED_FIFO`
//!   [`BUS_THREAD_PRIORITY`] where the process may ([`EmuStats::bus_thread_realtime`]), so the
//!   host's other load delays it no more than it would delay a servo's own processor.
//!
//! Servo 0 is the **right** wheel (default ID 1, mounted so positive = forward) and servo 1 the
//! **left** wheel (default ID 2, mounted mirrored: positive = backward), the usual layout of two
//! identical servos facing outwards.
//!
//! # Fault injection
//!
//! [`Faults`]: drop every Nth reply, corrupt the CRC of every Nth, stall every Nth by some ms,
//! latch an Overload hardware error (bit 5 of Hardware Error Status, Torque Enable → 0) at a time,
//! vanish (close the pty) at a time, go deaf (lose every byte the bridge sends) for a while. Times count from spawn or the last [`Emulator::reset`].
//!
//! # Why a wire-level fake
//!
//! The bridge's hard parts are bytes and time: stuffing, CRC, resync after a lost reply, timeouts,
//! stale bytes, watchdogs. An emulator that speaks the real protocol over a real tty exercises
//! all of them in CI, and the conformance suite can run against the bridge end to end.

use std::ffi::CStr;
use std::os::fd::{FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;

use rtdrive_control::plant::{PlantModel, Resistance, Slope, WheelFriction};
use rtdrive_control::{PlantInput, PlantState, RobotParams, Unicycle};

use crate::protocol::{self, inst, status_error, Decoder, PacketWriter, MAX_PACKET};
use crate::serial::{monotonic_ns, wire_time_ns, SerialPort};
use crate::table::{self, hw_error, mode, Field, Units, TABLE_SIZE};

/// One servo model's mechanics and defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoSpec {
    /// Model Number.
    pub model: u16,
    /// Firmware Version.
    pub firmware: u8,
    /// Register units.
    pub units: Units,
    /// Stall torque, N·m.
    pub stall_torque: f64,
    /// No-load speed, rad/s.
    pub no_load_speed: f64,
    /// Default Current Limit, units.
    pub current_limit: u16,
    /// Default Velocity Limit, units.
    pub velocity_limit: u32,
}

impl ServoSpec {
    /// XM430-W350 at 12 V: 4.1 N·m stall, 46 rpm no load.
    pub const XM430_W350: ServoSpec = ServoSpec {
        model: table::model::XM430_W350,
        firmware: 48,
        units: Units::XM430_W350,
        stall_torque: 4.1,
        no_load_speed: 46.0 * std::f64::consts::TAU / 60.0,
        current_limit: 1193,
        velocity_limit: 200,
    };

    /// XM540-W270 at 12 V: 10.6 N·m stall, 39 rpm no load.
    pub const XM540_W270: ServoSpec = ServoSpec {
        model: table::model::XM540_W270,
        firmware: 48,
        units: Units::XM540_W270,
        stall_torque: 10.6,
        no_load_speed: 39.0 * std::f64::consts::TAU / 60.0,
        current_limit: 2047,
        velocity_limit: 167,
    };
}

/// The emulator's default wheel friction, gear side: Coulomb 0.012 N·m (0.3 % of the
/// XM430-W350's 4.1 N·m stall torque) and viscous 0.003 N·m·s/rad (0.014 N·m more at its
/// 4.8 rad/s no-load speed). ROBOTIS publishes no friction figures; these are sized so that a
/// wheel back-drives by hand, as the servo's does, and so that friction alone never holds a
/// robot of a couple of kilograms on a 5° slope.
pub const XM430_FRICTION: WheelFriction = WheelFriction {
    viscous: 0.003,
    coulomb: 0.012,
};

/// Injected faults (all off by default).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Do not send every Nth reply.
    pub drop_every: Option<u32>,
    /// Corrupt the CRC of every Nth reply.
    pub corrupt_crc_every: Option<u32>,
    /// Delay every Nth reply by `stall_ms`.
    pub stall_every: Option<u32>,
    /// The delay of a stalled reply, ms.
    pub stall_ms: u32,
    /// Latch an Overload error on servo `overload_servo` at this time, s.
    pub overload_at_s: Option<f64>,
    /// Which servo (0 right, 1 left) overloads.
    pub overload_servo: usize,
    /// Close the pty at this time, s.
    pub vanish_at_s: Option<f64>,
    /// From this time, s, the servos hear nothing for `deaf_ms` (the bytes are lost, as on a
    /// loose cable): their Bus Watchdog sees the silence.
    pub deaf_at_s: Option<f64>,
    /// How long the servos stay deaf, ms.
    pub deaf_ms: u32,
}

/// How the emulator is set up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EmulatorConfig {
    /// The true robot (a scenario's `[robot]`).
    pub robot: RobotParams,
    /// Initial pose (at rest).
    pub initial: PlantState,
    /// IDs of the right and left servo.
    pub ids: [u8; 2],
    /// Mounting: +1 when servo-positive drives the wheel forward.
    pub signs: [f64; 2],
    /// Baud rate the replies are paced to.
    pub baud: u32,
    /// USB adapter latency added to every reply, µs.
    pub adapter_latency_us: u32,
    /// Servo model.
    pub servo: ServoSpec,
    /// Present Position at wheel angle 0, ticks (start near ±2³¹ to test the wrap).
    pub position_offset_ticks: [i64; 2],
    /// Faults.
    pub faults: Faults,
    /// Each wheel's friction ([`XM430_FRICTION`] by default).
    pub friction: WheelFriction,
    /// The floor's slope (flat by default).
    pub slope: Slope,
}

impl EmulatorConfig {
    /// Two XM430-W350 at 1 Mbps, IDs 1 (right) and 2 (left, mirrored), no faults.
    pub fn new(robot: RobotParams) -> Self {
        EmulatorConfig {
            robot,
            initial: PlantState {
                x: 0.0,
                y: 0.0,
                theta: 0.0,
                v: 0.0,
                omega: 0.0,
            },
            ids: [1, 2],
            signs: [1.0, -1.0],
            baud: 1_000_000,
            adapter_latency_us: 0,
            servo: ServoSpec::XM430_W350,
            position_offset_ticks: [0, 0],
            faults: Faults::default(),
            friction: XM430_FRICTION,
            slope: Slope::default(),
        }
    }
}

/// Counters of what the emulator saw and did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EmuStats {
    /// Valid instruction packets.
    pub instructions: u64,
    /// Packets that failed to decode (CRC, length).
    pub bad_packets: u64,
    /// Reply events sent (a Sync Read's statuses count once).
    pub replies: u64,
    /// Replies dropped by fault injection.
    pub dropped: u64,
    /// Replies sent with a corrupted CRC.
    pub corrupted: u64,
    /// Replies stalled.
    pub stalled: u64,
    /// Bus Watchdog trips.
    pub watchdog_trips: u64,
    /// Integration sub-steps (≤ 0.25 ms) in which a servo's commanded torque exceeded its
    /// Current Limit and was clamped to it.
    pub current_limited: u64,
    /// Times the bus thread itself was not scheduled for longer than [`HOST_STALL_NS`].
    pub host_stalls: u64,
    /// The longest of them, ns.
    pub host_stall_max_ns: u64,
    /// Bytes lost while deaf ([`Faults::deaf_at_s`]).
    pub deaf_bytes: u64,
    /// The bus thread runs `SCHED_FIFO` at [`BUS_THREAD_PRIORITY`] (the process may set it).
    pub bus_thread_realtime: bool,
}

/// The bus thread's `SCHED_FIFO` priority, below the daemons' (80): a servo has its own
/// processor, which the host's other load never delays. With two CPU-bound `nice 19` loops
/// beside them, 3 of the 4 bridge-on-emulator tests of `client/tests/dynamixel.rs` ended in a
/// Bus Watchdog trip while the bus thread ran as a normal thread, none in two runs at this one.
pub const BUS_THREAD_PRIORITY: i32 = 60;

/// Raises `thread` to `SCHED_FIFO` [`BUS_THREAD_PRIORITY`]; `false` where the process may not
/// (no `CAP_SYS_NICE`, no `RLIMIT_RTPRIO`): the emulator then runs as it is.
fn make_realtime(thread: &std::thread::JoinHandle<()>) -> bool {
    use std::os::unix::thread::JoinHandleExt;
    let param = libc::sched_param {
        sched_priority: BUS_THREAD_PRIORITY,
    };
    // SAFETY: pthread_setschedparam(3) on a thread that is not joined yet, a valid parameter.
    unsafe { libc::pthread_setschedparam(thread.as_pthread_t(), libc::SCHED_FIFO, &param) == 0 }
}

/// A gap in the bus thread's own loop (which wakes at least every millisecond) longer than this
/// is the host not running the emulator. It could not watch the bus meanwhile, so the Bus
/// Watchdog counts silence only from the end of such a gap: bytes the bridge wrote during it are
/// read first, as a servo with its own processor would have read them on time.
pub const HOST_STALL_NS: u64 = 10_000_000;

struct Servo {
    table: [u8; TABLE_SIZE],
    /// Output angle, rad (servo frame).
    angle: f64,
    last_instruction_ns: u64,
    torque: f64,
    /// Added to Present Position: a power-up or reboot restarts the multi-turn count within
    /// one turn.
    position_base: i64,
    /// Restarting (a Reboot, a power cycle) until then: it answers nothing.
    booting_until_ns: u64,
}

impl Servo {
    fn new(spec: &ServoSpec, id: u8, now: u64) -> Self {
        let mut t = [0u8; TABLE_SIZE];
        put(&mut t, table::MODEL_NUMBER, spec.model as u32);
        put(&mut t, table::FIRMWARE_VERSION, spec.firmware as u32);
        put(&mut t, table::ID, id as u32);
        put(&mut t, table::BAUD_RATE, 1);
        put(&mut t, table::RETURN_DELAY_TIME, 250);
        put(&mut t, table::OPERATING_MODE, mode::POSITION as u32);
        put(&mut t, table::CURRENT_LIMIT, spec.current_limit as u32);
        put(&mut t, table::VELOCITY_LIMIT, spec.velocity_limit);
        Servo {
            table: t,
            angle: 0.0,
            last_instruction_ns: now,
            torque: 0.0,
            position_base: 0,
            booting_until_ns: 0,
        }
    }

    fn get(&self, f: Field) -> u32 {
        get(&self.table, f)
    }

    /// A restart (Reboot instruction or power cycle) at `now`: the RAM area back to its
    /// power-up values (torque off, hardware error cleared, Bus Watchdog 0, goals 0), Present
    /// Position within one turn, and no answer for [`BOOT_NS`].
    fn restart(&mut self, now: u64, offset_ticks: i64, units: &Units) {
        for b in &mut self.table[table::RAM_START as usize..] {
            *b = 0;
        }
        let pos = offset_ticks + self.position_base + units.ticks(self.angle);
        self.position_base -= pos - pos.rem_euclid(TICKS_PER_TURN);
        self.booting_until_ns = now + BOOT_NS;
        self.torque = 0.0;
    }

    fn booting(&self, now: u64) -> bool {
        now < self.booting_until_ns
    }
}

/// Ticks of one output turn of an X-series servo.
const TICKS_PER_TURN: i64 = 4096;

/// How long an emulated servo takes to restart after a Reboot or a power cycle (it answers
/// nothing meanwhile). The e-Manual gives no figure; this is of the order seen on the bench.
pub const BOOT_NS: u64 = 100_000_000;

fn put(t: &mut [u8; TABLE_SIZE], f: Field, v: u32) {
    let a = f.addr as usize;
    t[a..a + f.len as usize].copy_from_slice(&v.to_le_bytes()[..f.len as usize]);
}

fn get(t: &[u8; TABLE_SIZE], f: Field) -> u32 {
    let a = f.addr as usize;
    let mut b = [0u8; 4];
    b[..f.len as usize].copy_from_slice(&t[a..a + f.len as usize]);
    u32::from_le_bytes(b)
}

struct World {
    config: EmulatorConfig,
    plant: Unicycle,
    servos: [Servo; 2],
    /// Integrated up to here, ns.
    t_ns: u64,
    /// Fault times count from here.
    t0_ns: u64,
    stats: EmuStats,
    vanish: bool,
    /// The servos hear nothing now ([`Faults::deaf_at_s`]).
    deaf: bool,
    /// The Bus Watchdog counts silence from here at the earliest (the end of the last host
    /// stall).
    watching_since_ns: u64,
    /// When the servos last sampled their present block for a (Fast) Sync Read, until the next
    /// goal write.
    sampled_at_ns: Option<u64>,
    /// Each reading's dead time: its sample → the first goal write after it, ns.
    dead_times_ns: Vec<u64>,
    /// The injected overload has happened (it latches once; a reboot clears it for good).
    overload_fired: bool,
}

/// At most this many dead times are kept (about 3 h at 1 kHz).
const MAX_DEAD_TIMES: usize = 10_000_000;

impl World {
    fn new(config: EmulatorConfig, now: u64) -> Self {
        World {
            plant: Unicycle::new(config.robot, PlantModel::Dynamic, config.initial)
                .with_resistance(Resistance {
                    friction: config.friction,
                    slope: config.slope,
                }),
            servos: [
                Servo::new(&config.servo, config.ids[0], now),
                Servo::new(&config.servo, config.ids[1], now),
            ],
            config,
            t_ns: now,
            t0_ns: now,
            stats: EmuStats::default(),
            vanish: false,
            deaf: false,
            watching_since_ns: now,
            sampled_at_ns: None,
            dead_times_ns: Vec::new(),
            overload_fired: false,
        }
    }

    fn restart_servo(&mut self, s: usize, now: u64) {
        let units = self.config.servo.units;
        let offset = self.config.position_offset_ticks[s];
        self.servos[s].restart(now, offset, &units);
        self.update_present();
    }

    fn servo_index(&self, id: u8) -> Option<usize> {
        self.config.ids.iter().position(|&i| i == id)
    }

    fn error_byte(&self, s: usize, error: u8) -> u8 {
        let hw = self.servos[s].get(table::HARDWARE_ERROR_STATUS);
        error | if hw != 0 { status_error::ALERT } else { 0 }
    }

    /// Wheel speeds (right, left) of the true robot.
    fn wheel_speeds(&self) -> [f64; 2] {
        let (r, l) = self.plant.wheel_speeds();
        [r, l]
    }

    /// Integrates the robot up to `now`.
    fn advance_to(&mut self, now: u64) {
        let t_rel = (now.saturating_sub(self.t0_ns)) as f64 * 1e-9;
        if let Some(t) = self.config.faults.overload_at_s {
            let s = self.config.faults.overload_servo.min(1);
            if t_rel >= t && !self.overload_fired {
                self.overload_fired = true;
                put(
                    &mut self.servos[s].table,
                    table::HARDWARE_ERROR_STATUS,
                    hw_error::OVERLOAD as u32,
                );
                put(&mut self.servos[s].table, table::TORQUE_ENABLE, 0);
            }
        }
        if let Some(t) = self.config.faults.vanish_at_s {
            if t_rel >= t {
                self.vanish = true;
            }
        }
        self.deaf =
            self.config.faults.deaf_at_s.is_some_and(|t| {
                t_rel >= t && t_rel < t + self.config.faults.deaf_ms as f64 * 1e-3
            });
        const H_NS: u64 = 250_000;
        while self.t_ns < now {
            let step = (now - self.t_ns).min(H_NS);
            self.substep(step as f64 * 1e-9);
            self.t_ns += step;
        }
        self.update_present();
    }

    /// Trips the Bus Watchdog of each servo that has heard no instruction for longer than it
    /// (only the bus thread calls this: only it watches the bus).
    fn watch_bus(&mut self, now: u64) {
        for s in 0..2 {
            let since = self.servos[s]
                .last_instruction_ns
                .max(self.watching_since_ns);
            let servo = &mut self.servos[s];
            let wd = servo.get(table::BUS_WATCHDOG);
            if (1..=127).contains(&wd)
                && servo.get(table::TORQUE_ENABLE) == 1
                && now.saturating_sub(since)
                    > wd as u64 * table::WATCHDOG_UNIT_MS as u64 * 1_000_000
            {
                put(
                    &mut servo.table,
                    table::BUS_WATCHDOG,
                    table::WATCHDOG_TRIPPED as u32,
                );
                self.stats.watchdog_trips += 1;
            }
        }
    }

    fn substep(&mut self, h: f64) {
        let spec = self.config.servo;
        let signs = self.config.signs;
        let w_wheel = self.wheel_speeds();
        // Per servo: Some(target wheel speed) for a velocity law, else a torque.
        let mut target = [None; 2];
        let mut torque_m = [0.0f64; 2];
        for s in 0..2 {
            let sv = &self.servos[s];
            let enabled =
                sv.get(table::TORQUE_ENABLE) == 1 && sv.get(table::HARDWARE_ERROR_STATUS) == 0;
            if !enabled {
                continue; // free-wheeling
            }
            let tripped = sv.get(table::BUS_WATCHDOG) == table::WATCHDOG_TRIPPED as u32;
            match (tripped, sv.get(table::OPERATING_MODE) as u8) {
                (false, mode::CURRENT) => {
                    torque_m[s] = spec.units.torque(sv.get(table::GOAL_CURRENT) as u16 as i16);
                }
                (false, mode::VELOCITY) => {
                    let g = spec
                        .units
                        .velocity_rad_s(sv.get(table::GOAL_VELOCITY) as i32);
                    target[s] = Some(signs[s] * g);
                }
                // Tripped watchdog, or a mode without a law here (position): stop.
                _ => target[s] = Some(0.0),
            }
        }
        if target.iter().any(|t| t.is_some()) {
            let p = self.config.robot;
            let a = [0, 1].map(|s| target[s].map_or(0.0, |g| (g - w_wheel[s]) / h));
            let force = p.mass * p.wheel_radius * (a[0] + a[1]) / 2.0;
            let moment = p.inertia * p.wheel_radius * (a[0] - a[1]) / p.axle_length;
            let fr = force * p.wheel_radius;
            let mr = 2.0 * moment * p.wheel_radius / p.axle_length;
            let wheel_tau = [(fr + mr) / 2.0, (fr - mr) / 2.0];
            for s in 0..2 {
                if target[s].is_some() {
                    torque_m[s] = signs[s] * wheel_tau[s];
                }
            }
        }
        let mut wheel_tau = [0.0; 2];
        for s in 0..2 {
            let limit_a = spec
                .units
                .current_a(self.servos[s].get(table::CURRENT_LIMIT) as u16 as i16);
            let max = (limit_a * spec.units.torque_constant).min(spec.stall_torque);
            let w_m = signs[s] * w_wheel[s];
            if torque_m[s].abs() > limit_a * spec.units.torque_constant {
                self.stats.current_limited += 1;
            }
            let mut tau = torque_m[s].clamp(-max, max);
            if tau * w_m > 0.0 {
                let avail = (spec.stall_torque * (1.0 - w_m.abs() / spec.no_load_speed)).max(0.0);
                tau = tau.clamp(-avail, avail);
            }
            self.servos[s].torque = tau;
            wheel_tau[s] = signs[s] * tau;
        }
        let input = PlantInput::WheelTorques {
            right: wheel_tau[0],
            left: wheel_tau[1],
        };
        // The dynamic model takes torques: never a mismatch.
        let _ = self.plant.advance(&input, h);
        let w_after = self.wheel_speeds();
        for s in 0..2 {
            self.servos[s].angle += signs[s] * 0.5 * (w_wheel[s] + w_after[s]) * h;
        }
    }

    fn update_present(&mut self) {
        let units = self.config.servo.units;
        let w = self.wheel_speeds();
        for s in 0..2 {
            let signs = self.config.signs;
            let offset = self.config.position_offset_ticks[s];
            let sv = &mut self.servos[s];
            let vel = units.velocity_units(signs[s] * w[s], u32::MAX >> 1);
            let pos = (offset + sv.position_base + units.ticks(sv.angle)) as i32; // wraps at 32 bits
            let cur = units.current_units(sv.torque / units.torque_constant, i16::MAX as u16);
            put(&mut sv.table, table::PRESENT_CURRENT, cur as u16 as u32);
            put(&mut sv.table, table::PRESENT_VELOCITY, vel as u32);
            put(&mut sv.table, table::PRESENT_POSITION, pos as u32);
        }
    }

    /// Applies a write to servo `s`; returns the status error code.
    fn write(&mut self, s: usize, addr: u16, data: &[u8]) -> u8 {
        let end = addr as usize + data.len();
        if data.is_empty() || end > TABLE_SIZE {
            return status_error::DATA_LENGTH;
        }
        let sv = &mut self.servos[s];
        let torque_on = sv.get(table::TORQUE_ENABLE) == 1;
        let overlaps =
            |f: Field| (addr as usize) < (f.addr + f.len) as usize && end > f.addr as usize;
        let read_only = addr < 7
            || overlaps(table::HARDWARE_ERROR_STATUS)
            || end > 120
            || (torque_on && addr < table::RAM_START);
        if read_only {
            return status_error::ACCESS;
        }
        let mut t = sv.table;
        t[addr as usize..end].copy_from_slice(data);
        let tripped = sv.get(table::BUS_WATCHDOG) == table::WATCHDOG_TRIPPED as u32;
        let goal_written = overlaps(table::GOAL_CURRENT) || overlaps(table::GOAL_VELOCITY);
        if goal_written && tripped {
            return status_error::DATA_RANGE;
        }
        let cur = get(&t, table::GOAL_CURRENT) as u16 as i16;
        let vel = get(&t, table::GOAL_VELOCITY) as i32;
        if (cur as i32).abs() > get(&t, table::CURRENT_LIMIT) as i32
            || vel.unsigned_abs() > get(&t, table::VELOCITY_LIMIT)
        {
            return status_error::DATA_RANGE;
        }
        let wd = get(&t, table::BUS_WATCHDOG);
        if overlaps(table::BUS_WATCHDOG) && wd > 127 {
            return status_error::DATA_RANGE;
        }
        if get(&t, table::TORQUE_ENABLE) == 1 && sv.get(table::HARDWARE_ERROR_STATUS) != 0 {
            return status_error::RESULT_FAIL;
        }
        sv.table = t;
        0
    }
}

/// A running emulator. Dropping it stops the thread and closes the pty.
pub struct Emulator {
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    path: String,
}

impl std::fmt::Debug for Emulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Emulator")
            .field("path", &self.path)
            .finish()
    }
}

/// Why the emulator could not start.
#[derive(Debug, thiserror::Error)]
pub enum SpawnError {
    /// A pty call failed.
    #[error("cannot create a pseudo-terminal ({step}): {source}")]
    Pty {
        /// Which call.
        step: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// Configuring an end failed.
    #[error(transparent)]
    Port(#[from] crate::serial::OpenError),
    /// The thread did not start.
    #[error("cannot start the emulator thread: {0}")]
    Thread(std::io::Error),
}

fn open_pty() -> Result<(OwnedFd, OwnedFd, String), SpawnError> {
    let err = |step| SpawnError::Pty {
        step,
        source: std::io::Error::last_os_error(),
    };
    // SAFETY: plain libc calls on a descriptor owned here; the name buffer is large enough.
    unsafe {
        let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC);
        if m < 0 {
            return Err(err("posix_openpt"));
        }
        let master = OwnedFd::from_raw_fd(m);
        if libc::grantpt(m) != 0 {
            return Err(err("grantpt"));
        }
        if libc::unlockpt(m) != 0 {
            return Err(err("unlockpt"));
        }
        let mut name = [0 as libc::c_char; 128];
        if libc::ptsname_r(m, name.as_mut_ptr(), name.len()) != 0 {
            return Err(err("ptsname_r"));
        }
        let path = CStr::from_ptr(name.as_ptr()).to_string_lossy().into_owned();
        let s = libc::open(
            name.as_ptr(),
            libc::O_RDWR | libc::O_NOCTTY | libc::O_CLOEXEC,
        );
        if s < 0 {
            return Err(err("open slave"));
        }
        Ok((master, OwnedFd::from_raw_fd(s), path))
    }
}

impl Emulator {
    /// Opens a pty and starts answering on it.
    pub fn spawn(config: EmulatorConfig) -> Result<Emulator, SpawnError> {
        let (master, slave, path) = open_pty()?;
        // The emulator keeps one slave descriptor open (raw mode), so the bridge can close and
        // reopen the port, or die, without the master seeing a hang-up.
        let keeper = SerialPort::from_fd(slave, config.baud)?;
        let port = SerialPort::from_fd(master, config.baud)?;
        let world = Arc::new(Mutex::new(World::new(config, monotonic_ns())));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let world = world.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("dxl-emu".into())
                .spawn(move || run(world, stop, port, keeper))
                .map_err(SpawnError::Thread)?
        };
        let realtime = make_realtime(&thread);
        world
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .stats
            .bus_thread_realtime = realtime;
        Ok(Emulator {
            world,
            stop,
            thread: Some(thread),
            path,
        })
    }

    /// The slave path to open (`/dev/pts/N`).
    pub fn path(&self) -> &str {
        &self.path
    }

    fn lock(&self) -> MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The true pose and body velocities.
    pub fn state(&self) -> PlantState {
        self.lock().plant.state()
    }

    /// The true wheel speeds (right, left), rad/s.
    pub fn wheel_speeds(&self) -> [f64; 2] {
        self.lock().wheel_speeds()
    }

    /// A copy of servo `s`'s control table (0 right, 1 left).
    pub fn table(&self, s: usize) -> [u8; TABLE_SIZE] {
        self.lock().servos[s].table
    }

    /// One register of servo `s`.
    pub fn register(&self, s: usize, f: Field) -> u32 {
        get(&self.lock().servos[s].table, f)
    }

    /// Counters.
    pub fn stats(&self) -> EmuStats {
        self.lock().stats
    }

    /// The loop's dead time as the servos see it, one per reading: from the moment they sampled
    /// their present block for a (Fast) Sync Read to the first goal write after it, ns. With a
    /// bridge that applies commands on arrival that write is the command computed from that
    /// reading, when it comes within the period; otherwise the next period's refresh of the held
    /// goal. In the emulator's clock (`CLOCK_MONOTONIC`), bus time and the host's included.
    /// From the `from`-th reading on (0: all since the start or [`reset`](Self::reset)).
    pub fn dead_times_ns(&self, from: usize) -> Vec<u64> {
        let w = self.lock();
        w.dead_times_ns.get(from..).unwrap_or_default().to_vec()
    }

    /// The dead times from the `from`-th reading on ([`dead_times_ns`](Self::dead_times_ns)):
    /// how many, and their value at each of `quantiles` (HdrHistogram's rank rule,
    /// `rtdrive_rt::cycle::quantile_rank`); `None` for each when there is none.
    pub fn dead_time_quantiles_ns<const N: usize>(
        &self,
        from: usize,
        quantiles: [f64; N],
    ) -> (usize, [Option<u64>; N]) {
        let mut d = self.dead_times_ns(from);
        d.sort_unstable();
        let n = d.len();
        let at = |q: f64| {
            let rank = rtdrive_rt::cycle::quantile_rank(q, n as u64) as usize;
            d.get(rank.checked_sub(1)?).copied()
        };
        (n, quantiles.map(at))
    }

    /// Back to power-on: robot at rest at the initial pose, default tables, counters and fault
    /// clocks from zero.
    pub fn reset(&self) {
        let mut w = self.lock();
        let config = w.config;
        *w = World::new(config, monotonic_ns());
    }

    /// Stops the emulated world for `d`, as a host that does not schedule the emulator would:
    /// the bus thread waits, bytes the bridge writes meanwhile queue in the pty, time goes on.
    pub fn hold_for(&self, d: std::time::Duration) {
        let _w = self.lock();
        std::thread::sleep(d);
    }

    /// Power-cycles both servos (the robot keeps rolling): RAM back to power-up values — torque
    /// off, Bus Watchdog 0 — and Present Position restarted within one turn, as when the
    /// servos' supply is cut and restored while the bridge is away.
    pub fn power_cycle(&self) {
        let mut w = self.lock();
        let now = monotonic_ns();
        w.advance_to(now);
        for s in 0..2 {
            w.restart_servo(s, now);
        }
    }

    /// Replaces the faults; fault times count from now (counters keep counting).
    pub fn set_faults(&self, faults: Faults) {
        let mut w = self.lock();
        w.config.faults = faults;
        w.t0_ns = monotonic_ns();
    }
}

/// How [`Emulator::publish_pose`] publishes the true pose on `rtdrive/<instance>/pose`, as a
/// motion-capture system would: at `rate_hz`, `delay_ms` late (the stamp is the time the pose
/// was true), with Gaussian noise of `noise_m` (x, y) and `noise_rad` (θ) standard deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseFeed {
    /// The instance to publish into.
    pub ipc: rtdrive_ipc::IpcConfig,
    /// Publishing rate, Hz.
    pub rate_hz: f64,
    /// Delay between the pose being true and its publication, ms.
    pub delay_ms: f64,
    /// Position noise, m (standard deviation).
    pub noise_m: f64,
    /// Heading noise, rad (standard deviation).
    pub noise_rad: f64,
    /// Noise seed.
    pub seed: u64,
}

impl PoseFeed {
    /// Noise-free, undelayed, 200 Hz.
    pub fn new(ipc: rtdrive_ipc::IpcConfig) -> Self {
        PoseFeed {
            ipc,
            rate_hz: 200.0,
            delay_ms: 0.0,
            noise_m: 0.0,
            noise_rad: 0.0,
            seed: 1,
        }
    }
}

/// The running pose feed; dropping it stops the thread.
pub struct PoseFeedHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<u64, String>>>,
}

impl PoseFeedHandle {
    /// Stops the feed; the number of poses published, or why it could not open its port.
    pub fn stop(mut self) -> Result<u64, String> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or(Ok(0), |t| {
            t.join().unwrap_or(Err("pose feed panicked".into()))
        })
    }
}

impl Drop for PoseFeedHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// xorshift64* and Box–Muller: enough for measurement noise, no dependency.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

impl Emulator {
    /// Publishes the true pose on `rtdrive/<instance>/pose` from a thread of its own (opens its
    /// own iceoryx2 node there).
    pub fn publish_pose(&self, feed: PoseFeed) -> std::io::Result<PoseFeedHandle> {
        let world = self.world.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("dxl-emu-pose".into())
            .spawn(move || pose_feed(world, stop2, feed))?;
        Ok(PoseFeedHandle {
            stop,
            thread: Some(thread),
        })
    }
}

fn pose_feed(
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    feed: PoseFeed,
) -> Result<u64, String> {
    let node = rtdrive_ipc::open_node(&feed.ipc, "rtdrive-dxl-emu").map_err(|e| e.to_string())?;
    let publisher = rtdrive_ipc::Publisher::<rtdrive_ipc::PoseSample>::builder(&node, &feed.ipc)
        .notifier(false)
        .create()
        .map_err(|e| e.to_string())?;
    let period_ns = (1e9 / feed.rate_hz.max(1.0)) as u64;
    let delay_ns = (feed.delay_ms.max(0.0) * 1e6) as u64;
    let mut noise = Noise(feed.seed.max(1));
    let mut queue: std::collections::VecDeque<(u64, PlantState)> = Default::default();
    let mut seq = 0u64;
    let mut next = monotonic_ns();
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        let (t, st) = {
            let mut w = world.lock().unwrap_or_else(|e| e.into_inner());
            w.advance_to(now);
            (w.t_ns, w.plant.state())
        };
        queue.push_back((t, st));
        while queue.len() > 1 && queue[1].0 + delay_ns <= now {
            queue.pop_front();
        }
        if let Some(&(t, st)) = queue.front().filter(|(t, _)| t + delay_ns <= now) {
            seq += 1;
            let mut p = rtdrive_ipc::PoseSample {
                seq,
                t_measured_ns: t,
                x: st.x + feed.noise_m * noise.gauss(),
                y: st.y + feed.noise_m * noise.gauss(),
                theta: st.theta + feed.noise_rad * noise.gauss(),
                flags: rtdrive_ipc::PoseSample::VALID,
                ..Default::default()
            };
            if feed.noise_m > 0.0 || feed.noise_rad > 0.0 {
                let (vp, va) = (feed.noise_m * feed.noise_m, feed.noise_rad * feed.noise_rad);
                p.covariance = [vp, 0.0, 0.0, 0.0, vp, 0.0, 0.0, 0.0, va];
                p.flags |= rtdrive_ipc::PoseSample::HAS_COVARIANCE;
            }
            let _ = publisher.publish(&p);
        }
        next += period_ns;
        let now = monotonic_ns();
        if next > now {
            std::thread::sleep(std::time::Duration::from_nanos(next - now));
        } else {
            next = now;
        }
    }
    Ok(seq)
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Reply {
    buf: [u8; 2 * MAX_PACKET],
    len: usize,
    due_ns: u64,
}

/// The bus thread's hold of the world: the time it got it, the world advanced to then, a gap in
/// the thread's own running counted as a host stall, and the Bus Watchdog checked.
struct BusThread {
    world: Arc<Mutex<World>>,
    last_held_ns: u64,
}

impl BusThread {
    fn hold(&mut self) -> (MutexGuard<'_, World>, u64) {
        let mut w = self.world.lock().unwrap_or_else(|e| e.into_inner());
        let now = monotonic_ns();
        let gap = now.saturating_sub(self.last_held_ns);
        if gap > HOST_STALL_NS {
            w.stats.host_stalls += 1;
            w.stats.host_stall_max_ns = w.stats.host_stall_max_ns.max(gap);
            w.watching_since_ns = now;
        }
        self.last_held_ns = now;
        w.advance_to(now);
        w.watch_bus(now);
        (w, now)
    }
}

fn run(world: Arc<Mutex<World>>, stop: Arc<AtomicBool>, port: SerialPort, keeper: SerialPort) {
    let mut port = Some(port);
    let mut keeper = Some(keeper);
    let mut dec = Decoder::new();
    let mut rx = [0u8; 256];
    let mut reply: Option<Reply> = None;
    let mut request_len = 0usize;
    // When the last request would have finished arriving on a real bus: packets written back
    // to back (a Sync Write then a Sync Read) queue behind each other on the wire.
    let mut wire_end_ns = 0u64;
    let mut bus = BusThread {
        world,
        last_held_ns: monotonic_ns(),
    };
    while !stop.load(Ordering::Relaxed) {
        let (now, vanish) = {
            let (w, now) = bus.hold();
            (now, w.vanish)
        };
        if vanish {
            port = None;
            keeper = None;
        }
        let Some(p) = port.as_ref() else {
            std::thread::sleep(std::time::Duration::from_millis(1));
            continue;
        };
        if let Some(r) = reply.as_ref() {
            if now >= r.due_ns {
                let _ = p.write_all(&r.buf[..r.len], now + 50_000_000);
                reply = None;
            }
        }
        let deadline = reply
            .as_ref()
            .map_or(now + 1_000_000, |r| r.due_ns.min(now + 1_000_000));
        let n = match p.read_until(&mut rx, deadline) {
            Ok(n) => n,
            Err(_) => {
                std::thread::sleep(std::time::Duration::from_millis(1));
                0
            }
        };
        let mut heard = n;
        if n > 0 {
            let (mut w, _) = bus.hold();
            if w.deaf {
                w.stats.deaf_bytes += n as u64;
                heard = 0;
            }
        }
        for &b in &rx[..heard] {
            if !dec.in_packet() {
                request_len = 0;
            }
            request_len += 1;
            match dec.push(b) {
                None => {}
                Some(Err(_)) => {
                    bus.hold().0.stats.bad_packets += 1;
                }
                Some(Ok(())) => {
                    let (mut w, t_rx) = bus.hold();
                    let mut r = Reply {
                        buf: [0; 2 * MAX_PACKET],
                        len: 0,
                        due_ns: 0,
                    };
                    wire_end_ns = wire_end_ns.max(t_rx) + wire_time_ns(request_len, w.config.baud);
                    if handle(&mut w, &dec.packet(), &mut r) {
                        // A new request while a reply is pending: the old one is abandoned.
                        let baud = w.config.baud;
                        let first = w.servo_index(dec.packet().id).unwrap_or(0);
                        let rdt = w.servos[first].get(table::RETURN_DELAY_TIME) as u64 * 2_000;
                        r.due_ns = wire_end_ns
                            + rdt
                            + wire_time_ns(r.len, baud)
                            + w.config.adapter_latency_us as u64 * 1_000;
                        if inject(&mut w, &mut r) {
                            reply = Some(r);
                        } else {
                            reply = None;
                        }
                    }
                }
            }
        }
    }
    drop(keeper);
}

/// Applies reply faults; `false`: drop it.
fn inject(w: &mut World, r: &mut Reply) -> bool {
    w.stats.replies += 1;
    let k = w.stats.replies;
    let f = w.config.faults;
    let hit = |every: Option<u32>| every.is_some_and(|n| n > 0 && k.is_multiple_of(n as u64));
    if hit(f.drop_every) {
        w.stats.dropped += 1;
        return false;
    }
    if hit(f.corrupt_crc_every) && r.len > 0 {
        r.buf[r.len - 1] ^= 0xA5;
        w.stats.corrupted += 1;
    }
    if hit(f.stall_every) {
        r.due_ns += f.stall_ms as u64 * 1_000_000;
        w.stats.stalled += 1;
    }
    true
}

fn le16(b: &[u8], i: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*b.get(i)?, *b.get(i + 1)?]))
}

/// Executes one instruction; fills `r` and returns `true` when a reply is due.
fn handle(w: &mut World, p: &protocol::Packet<'_>, r: &mut Reply) -> bool {
    if p.instruction == inst::STATUS {
        return false;
    }
    w.stats.instructions += 1;
    let now = w.t_ns;
    for s in &mut w.servos {
        s.last_instruction_ns = now;
    }
    let params = p.params;
    // A restarting servo hears nothing.
    let single = w.servo_index(p.id).filter(|&s| !w.servos[s].booting(now));
    let status = |r: &mut Reply, id: u8, err: u8, data: &[u8]| {
        r.len = protocol::status(&mut r.buf, id, err, data).unwrap_or(0);
        r.len > 0
    };
    match p.instruction {
        inst::PING => match single {
            Some(s) => {
                let sv = &w.servos[s];
                let model = sv.get(table::MODEL_NUMBER) as u16;
                let fw = sv.get(table::FIRMWARE_VERSION) as u8;
                let e = w.error_byte(s, 0);
                let m = model.to_le_bytes();
                status(r, p.id, e, &[m[0], m[1], fw])
            }
            None => false,
        },
        inst::READ => {
            let Some(s) = single else { return false };
            match (le16(params, 0), le16(params, 2)) {
                (Some(addr), Some(len)) if addr as usize + len as usize <= TABLE_SIZE => {
                    let e = w.error_byte(s, 0);
                    let t = w.servos[s].table;
                    status(r, p.id, e, &t[addr as usize..(addr + len) as usize])
                }
                _ => {
                    let e = w.error_byte(s, status_error::DATA_LENGTH);
                    status(r, p.id, e, &[])
                }
            }
        }
        inst::REBOOT => {
            let Some(s) = single else { return false };
            // The status first, then the restart (which clears the hardware error).
            let ok = status(r, p.id, 0, &[]);
            w.restart_servo(s, now);
            ok
        }
        inst::WRITE => {
            let Some(s) = single else { return false };
            let err = match le16(params, 0) {
                Some(addr) => w.write(s, addr, &params[2..]),
                None => status_error::DATA_LENGTH,
            };
            let e = w.error_byte(s, err);
            status(r, p.id, e, &[])
        }
        inst::SYNC_WRITE => {
            let (Some(addr), Some(len)) = (le16(params, 0), le16(params, 2)) else {
                return false;
            };
            let len = len as usize;
            if len == 0 {
                return false;
            }
            let mut blocks = params[4..].chunks_exact(len + 1);
            for b in &mut blocks {
                if let Some(s) = w.servo_index(b[0]).filter(|&s| !w.servos[s].booting(now)) {
                    w.write(s, addr, &b[1..]);
                }
            }
            if addr == table::GOAL_CURRENT.addr || addr == table::GOAL_VELOCITY.addr {
                if let Some(t) = w.sampled_at_ns.take() {
                    if w.dead_times_ns.len() < MAX_DEAD_TIMES {
                        w.dead_times_ns.push(now.saturating_sub(t));
                    }
                }
            }
            false
        }
        inst::SYNC_READ | inst::FAST_SYNC_READ => {
            let (Some(addr), Some(len)) = (le16(params, 0), le16(params, 2)) else {
                return false;
            };
            let (addr, len) = (addr as usize, len as usize);
            if addr + len > TABLE_SIZE {
                return false;
            }
            let ids = &params[4..];
            let mut ours_buf = [0usize; 2];
            let mut n_ours = 0;
            for &id in ids {
                if let Some(s) = w.servo_index(id).filter(|&s| !w.servos[s].booting(now)) {
                    if n_ours < 2 {
                        ours_buf[n_ours] = s;
                        n_ours += 1;
                    }
                }
            }
            let ours = &ours_buf[..n_ours];
            if ours.is_empty() {
                return false;
            }
            // A reading of the present block (not the bridge's check of a register) starts the
            // dead time that the next goal write ends.
            let present = table::PRESENT_BLOCK;
            if addr <= present.addr as usize && addr + len >= (present.addr + present.len) as usize
            {
                w.sampled_at_ns = Some(now);
            }
            if p.instruction == inst::SYNC_READ {
                let mut off = 0;
                for &s in ours {
                    let e = w.error_byte(s, 0);
                    let id = w.config.ids[s];
                    let t = w.servos[s].table;
                    match protocol::status(&mut r.buf[off..], id, e, &t[addr..addr + len]) {
                        Ok(n) => off += n,
                        Err(_) => return false,
                    }
                }
                r.len = off;
                true
            } else {
                let mut pw = PacketWriter::new(&mut r.buf, protocol::BROADCAST_ID, inst::STATUS);
                for (k, &s) in ours.iter().enumerate() {
                    let e = w.error_byte(s, 0);
                    let id = w.config.ids[s];
                    pw.u8(e).u8(id).bytes(&w.servos[s].table[addr..addr + len]);
                    if k + 1 < ours.len() {
                        let crc = pw.running_crc();
                        pw.u16(crc);
                    }
                }
                match pw.finish() {
                    Ok(n) => {
                        r.len = n;
                        true
                    }
                    Err(_) => false,
                }
            }
        }
        _ => match single {
            Some(s) => {
                let e = w.error_byte(s, status_error::INSTRUCTION);
                status(r, p.id, e, &[])
            }
            None => false,
        },
    }
}
