//! The external pose (`rtdrive/<instance>/pose`): one source, a bounded rate, and fixes that
//! cannot steer.
//!
//! # Overview
//!
//! Any local process may publish on the pose service, and a pose is what the controller steers
//! by. So a fix passes two gates before it becomes the bridge's pose:
//!
//! * **[`PoseReceiver`]**, on a thread of its own (not the real-time one: iceoryx2 maps each new
//!   publisher's memory on the thread that receives, and logging is not for the loop), takes the
//!   samples with their [`Origin`] and keeps only **one source**: the publisher of the node named
//!   by `[plant.dynamixel] pose_source` (the first one seen; another one of that name takes over
//!   only after the first has been silent for [`SOURCE_SILENT_NS`]), and the operator's
//!   `rtdrive reset --pose` (the instance's `rtdrive-client-<instance>` node). Every other
//!   publisher's samples are counted (`foreign`) and dropped: a second localiser, a script, a
//!   flood. It wakes at `pose_max_rate_hz` and hands on the newest sample of the source each
//!   time (**newest wins**): more samples than that rate are counted (`superseded`), and since
//!   iceoryx2 queues each publisher's samples apart, a flood overwrites only its own queue.
//!   Once a second, when anything was dropped, it says so in one log line.
//! * **[`PoseGate`]**, in the bridge's period, judges each new fix from [`PoseCell`] once:
//!   refused and counted when it is not finite or lies beyond the workspace
//!   (`|x|`, `|y|` > `[workspace] position_max`, `|θ|` > [`THETA_MAX`]), when it is stamped
//!   more than `pose_future_ms` in the future (its age would otherwise be 0 for ever), when it
//!   is older than `pose_max_age_ms`, and when it lies further than `pose_max_jump_m` (or
//!   `pose_max_jump_rad`) from the pose the odometry carried on. A jump is not refused for
//!   ever: once `pose_relocalize_fixes` refused fixes in a row agree with each other — their
//!   offsets from the odometry within the same `pose_max_jump_m` / `pose_max_jump_rad` of the
//!   first's — the newest is taken as a **re-localisation** (counted, and logged by the
//!   receiver's thread), so that odometry that drifted, or a robot that was carried, recovers.
//!   The first fix of a bridge whose pose is not known yet (started at `start_pose`, or its
//!   saved odometry refused) and the operator's are taken without the jump test.
//!
//! The counters ([`PoseCounters`]) are atomics both sides write and the daemon reports.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use rtdrive_ipc::{IpcConfig, IpcNode, Origin, PoseSample, PoseSubscriber};

/// The largest heading a fix may carry, rad: beyond it a lifted angle means nothing a
/// localiser measured (and its resolution as a double is coarse).
pub const THETA_MAX: f64 = 1.0e6;

/// How long the source's publisher must be silent before another publisher of the source's
/// node name may take its place (a restarted localiser), ns.
pub const SOURCE_SILENT_NS: u64 = 1_000_000_000;

/// The newest fix handed to the bridge: a seqlock (one writer, the receiver's thread; one
/// reader, the bridge's real-time thread). Wait-free to write, no allocation either side.
#[derive(Debug, Default)]
pub struct PoseCell {
    /// Even: stable; odd: a write is under way. 0: never written.
    seq: AtomicU64,
    /// `seq`, `t_measured_ns`, x, y, θ (bits), `flags | operator << 32`.
    words: [AtomicU64; 6],
}

/// A fix as the bridge gets it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    /// Which write of the cell this is (new fixes have larger ones).
    pub generation: u64,
    /// The sample.
    pub pose: PoseSample,
    /// From the operator (`rtdrive reset --pose`), not the localiser.
    pub operator: bool,
}

impl PoseCell {
    /// Stores `p` (one writer). Wait-free, no allocation.
    pub fn publish(&self, p: &PoseSample, operator: bool) {
        let s = self.seq.load(Ordering::Relaxed);
        self.seq.store(s.wrapping_add(1), Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        let words = [
            p.seq,
            p.t_measured_ns,
            p.x.to_bits(),
            p.y.to_bits(),
            p.theta.to_bits(),
            u64::from(p.flags) | (u64::from(operator) << 32),
        ];
        for (cell, v) in self.words.iter().zip(words) {
            cell.store(v, Ordering::Relaxed);
        }
        self.seq.store(s.wrapping_add(2), Ordering::Release);
    }

    /// The newest fix, or `None` before the first [`publish`](Self::publish).
    pub fn read(&self) -> Option<Fix> {
        loop {
            let s0 = self.seq.load(Ordering::Acquire);
            if s0 == 0 {
                return None;
            }
            if s0 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let w = [0, 1, 2, 3, 4, 5].map(|i| self.words[i].load(Ordering::Relaxed));
            std::sync::atomic::fence(Ordering::Acquire);
            if self.seq.load(Ordering::Relaxed) == s0 {
                return Some(Fix {
                    generation: s0 / 2,
                    pose: PoseSample {
                        seq: w[0],
                        t_measured_ns: w[1],
                        x: f64::from_bits(w[2]),
                        y: f64::from_bits(w[3]),
                        theta: f64::from_bits(w[4]),
                        flags: w[5] as u32,
                        ..Default::default()
                    },
                    operator: (w[5] >> 32) & 1 == 1,
                });
            }
        }
    }
}

/// What happened to the poses, counted by both gates. Relaxed atomics: counts, not ordering.
#[derive(Debug, Default)]
pub struct PoseCounters {
    /// Samples taken off the service by the receiver.
    pub received: AtomicU64,
    /// Samples handed to the bridge (the source's newest per wake-up, and the operator's).
    pub handed: AtomicU64,
    /// The source's samples replaced by a newer one before they were handed on (above
    /// `pose_max_rate_hz`).
    pub superseded: AtomicU64,
    /// Samples of any other publisher (a second localiser, a script, a flood): dropped.
    pub foreign: AtomicU64,
    /// Samples never received at all: overwritten in their publisher's full queue before a
    /// wake-up took them (gaps in each publisher's `seq`; a flood's bulk).
    pub overwritten: AtomicU64,
    /// The source's samples without `VALID` (the localiser lost track): dropped.
    pub not_valid: AtomicU64,
    /// Fixes the bridge took (re-localisations and the operator's included).
    pub accepted: AtomicU64,
    /// Refused: stamped more than `pose_future_ms` ahead.
    pub future: AtomicU64,
    /// Not used: older than `pose_max_age_ms` when the bridge saw them.
    pub stale: AtomicU64,
    /// Refused: not finite, or beyond the workspace.
    pub outside: AtomicU64,
    /// Refused: further than `pose_max_jump_m` / `pose_max_jump_rad` from the odometry.
    pub jumps: AtomicU64,
    /// Jumps taken after `pose_relocalize_fixes` agreeing fixes.
    pub relocalizations: AtomicU64,
    /// Of the accepted, the operator's.
    pub operator: AtomicU64,
    /// The last re-localisation: the pose taken and how far it moved the pose (x, y, θ, m),
    /// f64 bits; written before `relocalizations` is incremented.
    pub last_relocalization: [AtomicU64; 4],
}

/// A copy of [`PoseCounters`], for reports and logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct PoseCounts {
    /// [`PoseCounters::received`].
    pub received: u64,
    /// [`PoseCounters::handed`].
    pub handed: u64,
    /// [`PoseCounters::superseded`].
    pub superseded: u64,
    /// [`PoseCounters::foreign`].
    pub foreign: u64,
    /// [`PoseCounters::overwritten`].
    pub overwritten: u64,
    /// [`PoseCounters::not_valid`].
    pub not_valid: u64,
    /// [`PoseCounters::accepted`].
    pub accepted: u64,
    /// [`PoseCounters::future`].
    pub future: u64,
    /// [`PoseCounters::stale`].
    pub stale: u64,
    /// [`PoseCounters::outside`].
    pub outside: u64,
    /// [`PoseCounters::jumps`].
    pub jumps: u64,
    /// [`PoseCounters::relocalizations`].
    pub relocalizations: u64,
    /// [`PoseCounters::operator`].
    pub operator: u64,
}

impl PoseCounters {
    /// Every count now.
    pub fn snapshot(&self) -> PoseCounts {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        PoseCounts {
            received: g(&self.received),
            handed: g(&self.handed),
            superseded: g(&self.superseded),
            foreign: g(&self.foreign),
            overwritten: g(&self.overwritten),
            not_valid: g(&self.not_valid),
            accepted: g(&self.accepted),
            future: g(&self.future),
            stale: g(&self.stale),
            outside: g(&self.outside),
            jumps: g(&self.jumps),
            relocalizations: g(&self.relocalizations),
            operator: g(&self.operator),
        }
    }

    fn bump(a: &AtomicU64) {
        a.fetch_add(1, Ordering::Relaxed);
    }

    /// The last re-localisation: `([x, y, θ], moved by m)`.
    pub fn last_relocalization(&self) -> ([f64; 3], f64) {
        let v = [0, 1, 2, 3]
            .map(|i| f64::from_bits(self.last_relocalization[i].load(Ordering::Acquire)));
        ([v[0], v[1], v[2]], v[3])
    }
}

/// The bridge's bounds on a fix (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseLimits {
    /// `pose_max_age_ms`, ns (0: no fix is ever fresh).
    pub max_age_ns: u64,
    /// `pose_future_ms`, ns.
    pub future_ns: u64,
    /// `pose_max_jump_m`.
    pub max_jump_m: f64,
    /// `pose_max_jump_rad`.
    pub max_jump_rad: f64,
    /// `pose_relocalize_fixes`.
    pub relocalize_fixes: u32,
    /// The workspace's bound on |x| and |y|, m.
    pub position_max: f64,
}

/// What [`PoseGate::judge`] made of a fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Taken: within the jump bound, or the first fix of an unknown pose. The pose to take
    /// (heading lifted to the odometry's turn).
    Accepted([f64; 3]),
    /// Taken as a re-localisation after agreeing fixes.
    Relocalized([f64; 3]),
    /// The operator's: taken.
    Operator([f64; 3]),
    /// Refused: not finite, or beyond the workspace.
    Outside,
    /// Refused: stamped in the future beyond the tolerance.
    Future,
    /// Not used: too old.
    Stale,
    /// Refused: too far from the odometry (the `n`th of a streak that may still agree).
    Jump,
}

/// `a - b` folded into (−π, π].
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    if d > std::f64::consts::PI {
        d - std::f64::consts::TAU
    } else {
        d
    }
}

/// The bridge's judge of fixes (module docs). Real-time safe: no allocation, no I/O.
#[derive(Debug, Clone)]
pub struct PoseGate {
    limits: PoseLimits,
    /// Refused jumps in a row that agree with the first of them.
    streak: u32,
    /// The first of the streak's offset from the odometry: dx, dy, dθ.
    streak_offset: [f64; 3],
}

impl PoseGate {
    /// A gate with `limits`.
    pub fn new(limits: PoseLimits) -> Self {
        PoseGate {
            limits,
            streak: 0,
            streak_offset: [0.0; 3],
        }
    }

    /// The limits.
    pub fn limits(&self) -> &PoseLimits {
        &self.limits
    }

    /// Judges `fix` at `now_ns` against the odometry's `pose`; `known`: the pose is measured
    /// (a fix was taken, or the saved odometry resumed), so a jump from it is a jump.
    pub fn judge(&mut self, fix: &Fix, now_ns: u64, pose: &[f64; 3], known: bool) -> Verdict {
        let p = &fix.pose;
        let l = &self.limits;
        let verdict = if !(p.x.is_finite() && p.y.is_finite() && p.theta.is_finite())
            || p.x.abs() > l.position_max
            || p.y.abs() > l.position_max
            || p.theta.abs() > THETA_MAX
        {
            Verdict::Outside
        } else if p.t_measured_ns > now_ns.saturating_add(l.future_ns) {
            Verdict::Future
        } else if l.max_age_ns == 0 || now_ns.saturating_sub(p.t_measured_ns) > l.max_age_ns {
            Verdict::Stale
        } else {
            let dth = angle_diff(p.theta, pose[2]);
            // The fix's heading on the odometry's turn: a localiser's θ in (−π, π] must not
            // turn the robot's lifted heading by 2π.
            let lifted = [p.x, p.y, pose[2] + dth];
            let offset = [p.x - pose[0], p.y - pose[1], dth];
            if fix.operator {
                Verdict::Operator(lifted)
            } else if !known
                || (offset[0].hypot(offset[1]) <= l.max_jump_m && dth.abs() <= l.max_jump_rad)
            {
                Verdict::Accepted(lifted)
            } else {
                let agrees = self.streak > 0
                    && (offset[0] - self.streak_offset[0]).hypot(offset[1] - self.streak_offset[1])
                        <= l.max_jump_m
                    && angle_diff(offset[2], self.streak_offset[2]).abs() <= l.max_jump_rad;
                if agrees {
                    self.streak += 1;
                } else {
                    self.streak = 1;
                    self.streak_offset = offset;
                }
                if self.streak >= l.relocalize_fixes {
                    self.streak = 0;
                    return Verdict::Relocalized(lifted);
                }
                return Verdict::Jump;
            }
        };
        // Anything but a jump ends a streak: the fixes must agree one after another.
        self.streak = 0;
        verdict
    }
}

/// Which kind of sender a node is to the receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sender {
    Source,
    Operator,
    Foreign,
}

/// How the receiver picks its source.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceiverConfig {
    /// The iceoryx2 node name of the localiser (`pose_source`); empty: none (the operator's
    /// poses only).
    pub source: String,
    /// `pose_max_rate_hz`: wake-ups per second, one fix handed on per wake-up at most.
    pub max_rate_hz: f64,
}

/// Node ids remembered; a full cache is emptied (a flood of new nodes costs a lookup each).
const NAME_CACHE: usize = 64;

/// Samples taken per wake-up at most (every publisher's queue, twice over).
const DRAIN_LIMIT: usize = 4 * 8 * 2;

/// The non-real-time side (module docs): takes the pose service's samples, keeps the source's
/// newest and the operator's, and hands them to the bridge through a [`PoseCell`].
pub struct PoseReceiver {
    sub: PoseSubscriber,
    ipc: IpcConfig,
    source: String,
    operator: String,
    senders: HashMap<u128, Sender>,
    /// The source's publisher and when it last sent.
    source_publisher: Option<(u128, u64)>,
    cell: Arc<PoseCell>,
    counters: Arc<PoseCounters>,
    /// Counts at the last summary, and when it was.
    summarized: (PoseCounts, u64),
    relocalizations_logged: u64,
    /// Other publishers seen since the last summary.
    foreign_publishers: Vec<u128>,
    /// Each publisher's last `seq` (at most [`NAME_CACHE`]), for the samples it lost.
    last_seq: HashMap<u128, u64>,
}

impl PoseReceiver {
    /// A receiver on `node` (create it on the thread that polls: iceoryx2 ports stay on their
    /// thread), handing fixes into `cell`.
    pub fn new(
        node: &IpcNode,
        ipc: &IpcConfig,
        cfg: &ReceiverConfig,
        cell: Arc<PoseCell>,
        counters: Arc<PoseCounters>,
    ) -> Result<Self, rtdrive_ipc::OpenError> {
        let sub = rtdrive_ipc::Subscriber::builder(node, ipc)
            .history(true)
            .create()?;
        let operator = match ipc.instance_name() {
            Ok(i) => rtdrive_ipc::node_name(rtdrive_ipc::Role::Client, &i),
            Err(_) => String::new(),
        };
        Ok(PoseReceiver {
            sub,
            ipc: ipc.clone(),
            source: cfg.source.clone(),
            operator,
            senders: HashMap::new(),
            source_publisher: None,
            cell,
            counters,
            summarized: (PoseCounts::default(), 0),
            relocalizations_logged: 0,
            foreign_publishers: Vec::new(),
            last_seq: HashMap::new(),
        })
    }

    fn sender(&mut self, node: u128) -> Sender {
        if let Some(&s) = self.senders.get(&node) {
            return s;
        }
        let name = rtdrive_ipc::alive_node_names(&self.ipc)
            .ok()
            .and_then(|all| all.into_iter().find(|(id, _)| *id == node))
            .map(|(_, n)| n);
        let s = match name {
            Some(n) if !self.source.is_empty() && n == self.source => Sender::Source,
            Some(n) if !self.operator.is_empty() && n == self.operator => Sender::Operator,
            _ => Sender::Foreign,
        };
        if self.senders.len() >= NAME_CACHE {
            self.senders.clear();
        }
        self.senders.insert(node, s);
        s
    }

    /// One wake-up at `now_ns`: drains what came since the last (bounded), hands the source's
    /// newest valid sample and the operator's newest to the cell.
    pub fn poll(&mut self, now_ns: u64) {
        let mut newest: Option<PoseSample> = None;
        let mut operator: Option<PoseSample> = None;
        for _ in 0..DRAIN_LIMIT {
            let Ok(Some((p, origin))) = self.sub.try_receive_with_origin() else {
                break;
            };
            PoseCounters::bump(&self.counters.received);
            if let Some(&last) = self.last_seq.get(&origin.publisher) {
                if p.seq > last + 1 {
                    self.counters
                        .overwritten
                        .fetch_add(p.seq - last - 1, Ordering::Relaxed);
                }
            } else if self.last_seq.len() >= NAME_CACHE {
                self.last_seq.clear();
            }
            self.last_seq.insert(origin.publisher, p.seq);
            match self.sender(origin.node) {
                Sender::Operator => {
                    if p.flags & PoseSample::VALID != 0 {
                        operator = Some(p);
                    } else {
                        PoseCounters::bump(&self.counters.not_valid);
                    }
                }
                Sender::Source if self.is_the_source(origin, now_ns) => {
                    if p.flags & PoseSample::VALID == 0 {
                        PoseCounters::bump(&self.counters.not_valid);
                        continue;
                    }
                    if newest.replace(p).is_some() {
                        PoseCounters::bump(&self.counters.superseded);
                    }
                }
                Sender::Source | Sender::Foreign => {
                    PoseCounters::bump(&self.counters.foreign);
                    if !self.foreign_publishers.contains(&origin.publisher)
                        && self.foreign_publishers.len() < 16
                    {
                        self.foreign_publishers.push(origin.publisher);
                    }
                }
            }
        }
        if let Some(p) = newest {
            self.cell.publish(&p, false);
            PoseCounters::bump(&self.counters.handed);
        }
        // The operator's last: it is the one to keep when both came.
        if let Some(p) = operator {
            self.cell.publish(&p, true);
            PoseCounters::bump(&self.counters.handed);
        }
    }

    /// Whether `origin`, a publisher of the source's node name, is the one source: the first
    /// seen, until it has been silent for [`SOURCE_SILENT_NS`].
    fn is_the_source(&mut self, origin: Origin, now_ns: u64) -> bool {
        match self.source_publisher {
            Some((id, _)) if id == origin.publisher => {
                self.source_publisher = Some((id, now_ns));
                true
            }
            Some((_, last)) if now_ns.saturating_sub(last) < SOURCE_SILENT_NS => false,
            _ => {
                self.source_publisher = Some((origin.publisher, now_ns));
                true
            }
        }
    }

    /// The log lines due at `now_ns`: each new re-localisation, and once a second, when
    /// anything was dropped or refused in it, what and how much.
    pub fn log_lines(&mut self, now_ns: u64) -> Vec<String> {
        let mut lines = Vec::new();
        let c = self.counters.snapshot();
        if c.relocalizations > self.relocalizations_logged {
            let (p, moved) = self.counters.last_relocalization();
            lines.push(format!(
                "pose: re-localised to ({:.3}, {:.3}, {:.3}) by fixes that agreed with each other \
                 (pose_relocalize_fixes), {:.3} m from the odometry ({} re-localisation(s) in all)",
                p[0], p[1], p[2], moved, c.relocalizations
            ));
            self.relocalizations_logged = c.relocalizations;
        }
        let (last, at) = self.summarized;
        if now_ns.saturating_sub(at) < 1_000_000_000 {
            return lines;
        }
        let d = |a: u64, b: u64| a.saturating_sub(b);
        let dropped = d(c.superseded, last.superseded)
            + d(c.foreign, last.foreign)
            + d(c.overwritten, last.overwritten)
            + d(c.not_valid, last.not_valid)
            + d(c.future, last.future)
            + d(c.outside, last.outside)
            + d(c.jumps, last.jumps);
        if dropped > 0 && at > 0 {
            lines.push(format!(
                "pose: in the last {:.1} s {} of {} samples taken ({} more overwritten unread in \
                 their publisher's queue): {} above pose_max_rate_hz (superseded), {} from {} other \
                 publisher(s) (foreign, dropped), {} not valid; the bridge refused {} stamped in \
                 the future, {} outside the workspace, {} jumps",
                (now_ns - at) as f64 * 1e-9,
                d(c.handed, last.handed),
                d(c.received, last.received),
                d(c.overwritten, last.overwritten),
                d(c.superseded, last.superseded),
                d(c.foreign, last.foreign),
                self.foreign_publishers.len(),
                d(c.not_valid, last.not_valid),
                d(c.future, last.future),
                d(c.outside, last.outside),
                d(c.jumps, last.jumps),
            ));
        }
        self.foreign_publishers.clear();
        self.summarized = (c, now_ns);
        lines
    }
}

/// The receiver on a thread of its own, and what the bridge needs of it.
pub struct PoseInput {
    /// The bridge's end ([`crate::DynamixelBackend::set_pose_input`]).
    pub cell: Arc<PoseCell>,
    /// Both sides' counts.
    pub counters: Arc<PoseCounters>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PoseInput {
    /// Starts the receiver on `ipc` (a node of its own named `node_name`), polling at
    /// `cfg.max_rate_hz`, passing every log line to `log`; returns once its first wake-up is
    /// done (a pose published before, the service's history, is then in the cell).
    pub fn spawn(
        ipc: &IpcConfig,
        node_name: &str,
        cfg: ReceiverConfig,
        log: impl Fn(&str) + Send + 'static,
    ) -> Result<PoseInput, String> {
        let cell = Arc::new(PoseCell::default());
        let counters = Arc::new(PoseCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
        let thread = {
            let (ipc, name) = (ipc.clone(), node_name.to_string());
            let (cell, counters, stop) = (cell.clone(), counters.clone(), stop.clone());
            std::thread::Builder::new()
                .name("plant-pose".into())
                .spawn(move || {
                    let made = rtdrive_ipc::open_node(&ipc, &name)
                        .map_err(|e| e.to_string())
                        .and_then(|node| {
                            PoseReceiver::new(&node, &ipc, &cfg, cell, counters)
                                .map(|r| (node, r))
                                .map_err(|e| e.to_string())
                        });
                    let (_node, mut r) = match made {
                        Ok(v) => v,
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    let period = std::time::Duration::from_secs_f64(1.0 / cfg.max_rate_hz);
                    r.poll(crate::serial::monotonic_ns());
                    let _ = ready_tx.send(Ok(()));
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::sleep(period);
                        let now = crate::serial::monotonic_ns();
                        r.poll(now);
                        for line in r.log_lines(now) {
                            log(&line);
                        }
                    }
                })
                .map_err(|e| e.to_string())?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(PoseInput {
                cell,
                counters,
                stop,
                thread: Some(thread),
            }),
            Ok(Err(e)) => {
                let _ = thread.join();
                Err(e)
            }
            Err(_) => {
                let _ = thread.join();
                Err("the pose thread ended before its first wake-up".into())
            }
        }
    }

    /// Stops the thread and returns the counts.
    pub fn stop(mut self) -> PoseCounts {
        self.halt();
        self.counters.snapshot()
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PoseInput {
    fn drop(&mut self) {
        self.halt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: PoseLimits = PoseLimits {
        max_age_ns: 50_000_000,
        future_ns: 2_000_000,
        max_jump_m: 0.25,
        max_jump_rad: 0.5,
        relocalize_fixes: 5,
        position_max: 10.0,
    };

    fn fix(x: f64, y: f64, theta: f64, t: u64) -> Fix {
        Fix {
            generation: 1,
            pose: PoseSample {
                t_measured_ns: t,
                x,
                y,
                theta,
                flags: PoseSample::VALID,
                ..Default::default()
            },
            operator: false,
        }
    }

    const NOW: u64 = 10_000_000_000;

    #[test]
    fn a_fix_in_the_future_beyond_the_tolerance_is_refused_and_one_within_it_taken() {
        let mut g = PoseGate::new(LIMITS);
        let pose = [0.0; 3];
        assert_eq!(
            g.judge(&fix(0.0, 0.0, 0.0, NOW + 2_000_001), NOW, &pose, true),
            Verdict::Future
        );
        assert_eq!(
            g.judge(&fix(0.0, 0.0, 0.0, u64::MAX), NOW, &pose, true),
            Verdict::Future
        );
        assert_eq!(
            g.judge(&fix(0.1, 0.0, 0.0, NOW + 1_000_000), NOW, &pose, true),
            Verdict::Accepted([0.1, 0.0, 0.0])
        );
        assert_eq!(
            g.judge(&fix(0.1, 0.0, 0.0, NOW - 50_000_001), NOW, &pose, true),
            Verdict::Stale
        );
    }

    #[test]
    fn a_fix_beyond_the_workspace_or_not_finite_is_refused() {
        let mut g = PoseGate::new(LIMITS);
        let pose = [0.0; 3];
        for (x, y, th) in [
            (10.5, 0.0, 0.0),
            (0.0, -1e300, 0.0),
            (f64::NAN, 0.0, 0.0),
            (0.0, 0.0, f64::INFINITY),
            (0.0, 0.0, 2e6),
        ] {
            assert_eq!(
                g.judge(&fix(x, y, th, NOW), NOW, &pose, false),
                Verdict::Outside,
                "{x} {y} {th}"
            );
        }
    }

    #[test]
    fn a_jump_is_refused_until_several_agreeing_fixes_relocalise_and_a_disagreeing_one_restarts_the_count(
    ) {
        let mut g = PoseGate::new(LIMITS);
        let pose = [1.0, 1.0, 0.0];
        // One fix 10 m away: refused.
        assert_eq!(
            g.judge(&fix(9.0, 8.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Jump
        );
        // Four agreeing fixes 2 m off (with noise), a disagreeing one, then five agreeing.
        for k in 0..4 {
            let n = 0.01 * k as f64;
            assert_eq!(
                g.judge(&fix(3.0 + n, 1.0, 0.0, NOW), NOW, &pose, true),
                Verdict::Jump
            );
        }
        assert_eq!(
            g.judge(&fix(1.0, 4.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Jump
        );
        for _ in 0..3 {
            assert_eq!(
                g.judge(&fix(3.0, 1.0, 0.0, NOW), NOW, &pose, true),
                Verdict::Jump
            );
        }
        assert_eq!(
            g.judge(&fix(3.0, 1.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Jump
        );
        assert_eq!(
            g.judge(&fix(3.0, 1.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Relocalized([3.0, 1.0, 0.0])
        );
        // A fix within the bound is taken at once; one in between ends a streak.
        assert_eq!(
            g.judge(&fix(1.2, 1.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Accepted([1.2, 1.0, 0.0])
        );
        for _ in 0..4 {
            assert_eq!(
                g.judge(&fix(3.0, 1.0, 0.0, NOW), NOW, &pose, true),
                Verdict::Jump
            );
        }
        assert_eq!(
            g.judge(&fix(3.0, 1.0, 0.0, NOW + 10_000_000), NOW, &pose, true),
            Verdict::Future
        );
        assert_eq!(
            g.judge(&fix(3.0, 1.0, 0.0, NOW), NOW, &pose, true),
            Verdict::Jump
        );
    }

    #[test]
    fn a_heading_jump_counts_and_a_wrapped_heading_is_lifted_to_the_odometrys_turn() {
        let mut g = PoseGate::new(LIMITS);
        // Odometry two turns and a bit round; the localiser says 0.1 rad.
        let pose = [0.0, 0.0, 2.0 * std::f64::consts::TAU + 0.05];
        match g.judge(&fix(0.0, 0.0, 0.1, NOW), NOW, &pose, true) {
            Verdict::Accepted(p) => assert!((p[2] - (pose[2] + 0.05)).abs() < 1e-12, "{p:?}"),
            v => panic!("{v:?}"),
        }
        assert_eq!(
            g.judge(&fix(0.0, 0.0, 0.1 + 1.0, NOW), NOW, &pose, true),
            Verdict::Jump
        );
    }

    #[test]
    fn an_unknown_pose_takes_its_first_fix_and_the_operators_pose_is_taken_whatever_the_jump() {
        let mut g = PoseGate::new(LIMITS);
        let pose = [0.0; 3];
        assert_eq!(
            g.judge(&fix(5.0, 5.0, 0.0, NOW), NOW, &pose, false),
            Verdict::Accepted([5.0, 5.0, 0.0])
        );
        let mut op = fix(-5.0, 5.0, 0.0, NOW);
        op.operator = true;
        assert_eq!(
            g.judge(&op, NOW, &pose, true),
            Verdict::Operator([-5.0, 5.0, 0.0])
        );
        // Not beyond the workspace, though.
        op.pose.x = 50.0;
        assert_eq!(g.judge(&op, NOW, &pose, true), Verdict::Outside);
    }

    #[test]
    fn the_cell_hands_the_newest_fix_with_a_new_generation() {
        let c = PoseCell::default();
        assert!(c.read().is_none());
        let mut p = PoseSample {
            seq: 7,
            t_measured_ns: 9,
            x: 1.5,
            y: -2.0,
            theta: 0.25,
            flags: PoseSample::VALID,
            ..Default::default()
        };
        c.publish(&p, false);
        let a = c.read().unwrap();
        assert_eq!((a.pose, a.operator), (p, false));
        p.seq = 8;
        c.publish(&p, true);
        let b = c.read().unwrap();
        assert!(b.generation > a.generation && b.operator && b.pose.seq == 8);
    }
}
