//! Odometry that survives a restart of the bridge.
//!
//! # Overview
//!
//! The bridge dead-reckons the pose from the servos' Present Position. A restarted bridge (a
//! crash and `Restart=on-failure`, a deploy, `systemctl restart`) would start again from
//! `start_pose` although the robot has not moved — or has moved by exactly what its wheels
//! turned. Present Position is multi-turn and kept by the servos while they have power, so a
//! pose together with the positions it belongs to (an [`OdometryAnchor`]) is enough to carry
//! the pose across the restart: the restarted bridge reads the positions once and integrates
//! the wheel turns since the anchor ([`resume`]), so the motion between the anchor being saved
//! and the restart (the robot coasting to a stop under its Bus Watchdog) is counted too.
//!
//! # Why a cell
//!
//! The anchor changes every period on the real-time thread, which must not do file I/O; the
//! daemon's non-real-time thread saves it. [`AnchorCell`] hands it over wait-free: a seqlock the
//! bridge writes (a few atomic stores per period) and a reader retries on a torn read.
//!
//! # A power cycle
//!
//! A power cycle resets Present Position to within one turn, so the wheel turns since the
//! anchor mean nothing then, even when they look plausible. The servos say it themselves: their
//! Bus Watchdog register is RAM, 0 after power-up, and the bridge arms it at every start and
//! never writes 0 at its end. A bridge that finds it 0 beside a saved anchor refuses the resume
//! ([`Resumed::PowerCycled`]); so does a wheel travel beyond `max_travel_m` (at most one turn:
//! more cannot be told from a power cycle's reset) or another pair of servos. A refused resume
//! leaves the pose unknown: the plant reports the fault `odometry_refused` until a pose is given
//! (an external pose, `rtdrive reset --pose X Y THETA`). With the Bus Watchdog off
//! (`bus_watchdog_ms = 0`) only the travel bound is left, and a power cycle of a servo whose
//! saved position lay within that bound of its power-up position cannot be detected.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

/// A pose and the servos' Present Position it was dead-reckoned to.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct OdometryAnchor {
    /// `[x, y, theta]`, m and rad, in the odometry's frame.
    pub pose: [f64; 3],
    /// Present Position of the right and left servo, raw ticks (32-bit, multi-turn).
    pub positions: [i32; 2],
    /// The servos' IDs (right, left): an anchor of other servos is not resumed.
    pub ids: [u8; 2],
}

/// What the start of a bridge did with its anchor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Resumed {
    /// No anchor was given: the pose started at `start_pose` (or an external pose).
    NoAnchor,
    /// The pose continued from the anchor; each wheel's travel since it, m.
    Resumed { travel_m: [f64; 2] },
    /// The wheels cannot have turned that far since the anchor (servos power-cycled, other
    /// servos): the pose started at `start_pose`.
    Refused { travel_m: [f64; 2] },
    /// The anchor names other servo IDs than the bridge's.
    OtherServos { ids: [u8; 2] },
    /// The servos were power-cycled since the anchor (their Bus Watchdog is no longer armed):
    /// their positions restarted within a turn.
    PowerCycled,
}

impl Resumed {
    /// The saved pose was not taken: the robot's pose is unknown until one is given.
    pub fn refused(&self) -> bool {
        matches!(
            self,
            Resumed::Refused { .. } | Resumed::OtherServos { .. } | Resumed::PowerCycled
        )
    }
}

impl std::fmt::Display for Resumed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Resumed::NoAnchor => write!(f, "no saved odometry: started at start_pose"),
            Resumed::Resumed { travel_m } => write!(
                f,
                "resumed the saved odometry (the wheels turned {:+.4} / {:+.4} m since)",
                travel_m[0], travel_m[1]
            ),
            Resumed::Refused { travel_m } => write!(
                f,
                "refused the saved odometry: the wheels would have turned {:+.3} / {:+.3} m since \
                 (servos power-cycled?); {UNKNOWN}",
                travel_m[0], travel_m[1]
            ),
            Resumed::OtherServos { ids } => write!(
                f,
                "refused the saved odometry: it is of servos {} / {}; {UNKNOWN}",
                ids[0], ids[1]
            ),
            Resumed::PowerCycled => write!(
                f,
                "refused the saved odometry: the servos were power-cycled since (their Bus \
                 Watchdog is no longer armed), so their positions restarted within a turn; \
                 {UNKNOWN}"
            ),
        }
    }
}

/// What a refused resume leaves.
const UNKNOWN: &str = "the pose is unknown until one is given (fault odometry_refused: \
                       `rtdrive reset --pose X Y THETA`, or an external pose)";

/// Where the restarted pose comes from: the anchor's pose advanced by the wheel travel since it
/// (`travel_m`, right and left, signed along the robot's forward direction), or `None` when a
/// wheel travelled farther than `max_travel_m`.
pub fn resume(
    anchor: &OdometryAnchor,
    travel_m: [f64; 2],
    axle_length: f64,
    max_travel_m: f64,
) -> Option<[f64; 3]> {
    if !travel_m
        .iter()
        .all(|d| d.is_finite() && d.abs() <= max_travel_m)
    {
        return None;
    }
    let mut pose = anchor.pose;
    advance_pose(&mut pose, travel_m, axle_length);
    Some(pose)
}

/// Dead reckoning of one step: `ds` the right and left wheel's travel, along an arc of constant
/// curvature (exact for a step of constant wheel speeds).
pub fn advance_pose(pose: &mut [f64; 3], ds: [f64; 2], axle_length: f64) {
    let d = (ds[0] + ds[1]) / 2.0;
    let dth = (ds[0] - ds[1]) / axle_length;
    let mid = pose[2] + dth / 2.0;
    pose[0] += d * mid.cos();
    pose[1] += d * mid.sin();
    pose[2] += dth;
}

/// The newest anchor, written by the bridge every period and read by another thread.
#[derive(Debug, Default)]
pub struct AnchorCell {
    /// Even: stable; odd: a write is under way. 0: never written.
    seq: AtomicU64,
    pose: [AtomicU64; 3],
    positions: AtomicU64,
    ids: AtomicU64,
    /// The start's [`Resumed`]: its kind (0: not started) and, for `OtherServos`, the anchor's
    /// IDs in bits 8..24.
    resumed: AtomicU64,
    /// The wheel travel of `Resumed` / `Refused`, f64 bits.
    travel: [AtomicU64; 2],
}

impl AnchorCell {
    /// Stores `a` (one writer: the bridge's thread). Wait-free, no allocation.
    pub fn publish(&self, a: &OdometryAnchor) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        for (cell, v) in self.pose.iter().zip(a.pose) {
            cell.store(v.to_bits(), Ordering::Relaxed);
        }
        let pos = (a.positions[0] as u32 as u64) | ((a.positions[1] as u32 as u64) << 32);
        self.positions.store(pos, Ordering::Relaxed);
        self.ids.store(
            u64::from(a.ids[0]) | (u64::from(a.ids[1]) << 8),
            Ordering::Relaxed,
        );
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The newest anchor, or `None` before the first [`publish`](Self::publish).
    pub fn read(&self) -> Option<OdometryAnchor> {
        loop {
            let s0 = self.seq.load(Ordering::Acquire);
            if s0 == 0 {
                return None;
            }
            if s0 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let pose = [0, 1, 2].map(|i| f64::from_bits(self.pose[i].load(Ordering::Relaxed)));
            let pos = self.positions.load(Ordering::Relaxed);
            let ids = self.ids.load(Ordering::Relaxed);
            std::sync::atomic::fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s0 {
                return Some(OdometryAnchor {
                    pose,
                    positions: [pos as u32 as i32, (pos >> 32) as u32 as i32],
                    ids: [ids as u8, (ids >> 8) as u8],
                });
            }
        }
    }

    /// Records what the start did with its anchor (the bridge's thread, at start).
    pub fn set_resumed(&self, r: Resumed) {
        let (code, travel) = match r {
            Resumed::NoAnchor => (1, [0.0; 2]),
            Resumed::Resumed { travel_m } => (2, travel_m),
            Resumed::Refused { travel_m } => (3, travel_m),
            Resumed::OtherServos { ids } => (
                4 | u64::from(ids[0]) << 8 | u64::from(ids[1]) << 16,
                [0.0; 2],
            ),
            Resumed::PowerCycled => (5, [0.0; 2]),
        };
        for (cell, v) in self.travel.iter().zip(travel) {
            cell.store(v.to_bits(), Ordering::Relaxed);
        }
        self.resumed.store(code, Ordering::Release);
    }

    /// What the start did with its anchor, once it has started.
    pub fn resumed(&self) -> Option<Resumed> {
        let code = self.resumed.load(Ordering::Acquire);
        let t = [0, 1].map(|i| f64::from_bits(self.travel[i].load(Ordering::Relaxed)));
        match code & 0xff {
            1 => Some(Resumed::NoAnchor),
            2 => Some(Resumed::Resumed { travel_m: t }),
            3 => Some(Resumed::Refused { travel_m: t }),
            4 => Some(Resumed::OtherServos {
                ids: [(code >> 8) as u8, (code >> 16) as u8],
            }),
            5 => Some(Resumed::PowerCycled),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cell_returns_what_was_published_bit_for_bit() {
        let cell = AnchorCell::default();
        assert_eq!(cell.read(), None);
        let a = OdometryAnchor {
            pose: [1.25, -0.5, std::f64::consts::PI],
            positions: [i32::MAX - 3, i32::MIN + 7],
            ids: [1, 2],
        };
        cell.publish(&a);
        assert_eq!(cell.read(), Some(a));
        assert_eq!(cell.resumed(), None);
        cell.set_resumed(Resumed::Refused {
            travel_m: [12.5, -3.0],
        });
        assert_eq!(
            cell.resumed(),
            Some(Resumed::Refused {
                travel_m: [12.5, -3.0]
            })
        );
    }

    #[test]
    fn a_reader_never_sees_a_torn_anchor() {
        let cell = std::sync::Arc::new(AnchorCell::default());
        let writer = {
            let cell = cell.clone();
            std::thread::spawn(move || {
                for k in 0..200_000i32 {
                    let v = f64::from(k);
                    cell.publish(&OdometryAnchor {
                        pose: [v, v, v],
                        positions: [k, -k],
                        ids: [1, 2],
                    });
                }
            })
        };
        loop {
            let done = writer.is_finished();
            if let Some(a) = cell.read() {
                let k = a.positions[0];
                assert_eq!(a.positions[1], -k);
                assert_eq!(a.pose, [f64::from(k); 3]);
                if done {
                    assert_eq!(k, 199_999);
                    break;
                }
            }
        }
        writer.join().unwrap();
    }

    #[test]
    fn resume_advances_the_pose_by_the_travel_and_refuses_beyond_the_limit() {
        let a = OdometryAnchor {
            pose: [1.0, 2.0, 0.0],
            ..Default::default()
        };
        assert_eq!(resume(&a, [0.0, 0.0], 0.2, 0.5), Some([1.0, 2.0, 0.0]));
        let p = resume(&a, [0.1, 0.1], 0.2, 0.5).unwrap();
        assert!((p[0] - 1.1).abs() < 1e-12 && p[1] == 2.0 && p[2] == 0.0);
        // Turning in place: the position stays, the heading turns by (dr - dl) / L.
        let p = resume(&a, [0.05, -0.05], 0.2, 0.5).unwrap();
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[2] - 0.5).abs() < 1e-12);
        assert_eq!(resume(&a, [0.6, 0.0], 0.2, 0.5), None);
        assert_eq!(resume(&a, [f64::NAN, 0.0], 0.2, 0.5), None);
    }
}
