//! The plant's command poll window (`RealtimeTiming::command_poll_ns`) over an in-memory
//! transport: after publishing a state the realtime cycle looks for the answering command
//! without blocking until it arrives or the window closes, then blocks in the listen window as
//! before. The grid runs at 10 Hz so that no preemption of the test outlasts a window.

mod common;

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use common::*;
use rtdrive_ipc::{CommandKind, StateSample, WheelTorqueCommand};
use rtdrive_loop::backend::SimulatorBackend;
use rtdrive_loop::plant::{CoreConfig, PlantCore, SharedStatus};
use rtdrive_loop::plant_loop::PlantLoop;
use rtdrive_loop::timing::RealtimeTiming;
use rtdrive_loop::transport::{PlantTransport, Wake};
use rtdrive_rt::{monotonic_now_ns, Handoff};

/// A controller that answers each state `delay_ns` after it was published.
struct Answering {
    delay_ns: u64,
    pending: Option<(u64, WheelTorqueCommand)>,
    seq: u64,
    /// Deadlines of the blocking waits.
    waits: Vec<u64>,
}

impl PlantTransport for Answering {
    type Error = Never;
    fn publish_state(&mut self, s: &StateSample) -> Result<(), Never> {
        self.seq += 1;
        let command = WheelTorqueCommand {
            seq: self.seq,
            answers_seq: s.seq,
            t_publish_ns: s.t_pub_ns + self.delay_ns,
            u: [0.1, 0.0],
            kind: CommandKind::ForceMoment as u32,
            incarnation: s.incarnation,
            ..Default::default()
        };
        self.pending = Some((s.t_pub_ns + self.delay_ns, command));
        Ok(())
    }
    fn notify_state(&mut self) -> Result<(), Never> {
        Ok(())
    }
    fn next_command(&mut self) -> Result<Option<WheelTorqueCommand>, Never> {
        let now = monotonic_now_ns();
        Ok(match self.pending {
            Some((due, c)) if due <= now => {
                self.pending = None;
                Some(c)
            }
            _ => None,
        })
    }
    fn wait_for_command_until(&mut self, deadline_ns: u64) -> Result<Wake, Never> {
        self.waits.push(deadline_ns);
        let until = self
            .pending
            .map_or(deadline_ns, |(due, _)| due.min(deadline_ns));
        let left = until.saturating_sub(monotonic_now_ns());
        std::thread::sleep(std::time::Duration::from_nanos(left));
        Ok(if until < deadline_ns {
            Wake::Ready
        } else {
            Wake::TimedOut
        })
    }
}

/// One realtime cycle of a 10 Hz plant whose controller answers after `delay_ns`, with a
/// command poll window of `window_ns`.
fn one_cycle(delay_ns: u64, window_ns: u64) -> PlantLoop<SimulatorBackend, Answering> {
    cycles(10.0, 1, delay_ns, window_ns)
}

/// `n` realtime cycles at `rate_hz`.
fn cycles(
    rate_hz: f64,
    n: usize,
    delay_ns: u64,
    window_ns: u64,
) -> PlantLoop<SimulatorBackend, Answering> {
    let mut setup = setup_of("tracking-bounded-torque");
    setup.rate_hz = rate_hz;
    let (records, records_rx) = Handoff::new(64).unwrap().split();
    let (events, events_rx) = Handoff::new(64).unwrap().split();
    std::mem::forget((records_rx, events_rx));
    let cfg = CoreConfig::for_setup(&setup, 3, true);
    let mut core = PlantCore::new(
        cfg,
        SimulatorBackend::from_setup(&setup),
        records,
        events,
        Arc::new(SharedStatus::default()),
    );
    core.start().unwrap();
    let io = Answering {
        delay_ns,
        pending: None,
        seq: 0,
        waits: Vec::new(),
    };
    let mut plant = PlantLoop::new(core, io);
    let timing = RealtimeTiming::for_period(cfg.period.ns).with_command_poll(window_ns);
    let mut clock = plant.start_realtime(timing).unwrap();
    let shutdown = AtomicBool::new(false);
    for _ in 0..n {
        assert_eq!(plant.realtime_cycle(&mut clock, &shutdown).unwrap(), None);
    }
    plant
}

#[test]
fn a_command_inside_the_poll_window_is_taken_without_blocking_for_it() {
    let plant = one_cycle(100_000, 50_000_000);
    let k = plant.core().counters();
    assert_eq!((k.command_polls, k.command_poll_hits), (1, 1));
    assert!(
        k.command_poll_ns <= 100_000,
        "polled from after the publish until the command, due 100 µs after it: {} ns",
        k.command_poll_ns
    );
    assert!(plant.core().latest_answered() && plant.core().has_fresh());
    // Then the listen window as before: one wait, to the window's close.
    assert_eq!(plant.transport().waits.len(), 1);
}

#[test]
fn a_command_after_the_poll_window_is_taken_by_the_blocking_listen() {
    let plant = one_cycle(20_000_000, 1_000_000);
    let k = plant.core().counters();
    assert_eq!(
        (k.command_polls, k.command_poll_hits),
        (1, 0),
        "the window ended empty"
    );
    assert!(k.command_poll_ns >= 1_000_000, "{} ns", k.command_poll_ns);
    assert!(plant.core().has_fresh(), "on time, through the listen");
    assert!(
        plant.transport().waits.len() >= 2,
        "woken by the command, then to the close"
    );
}

#[test]
fn no_window_means_no_poll() {
    let plant = one_cycle(100_000, 0);
    let k = plant.core().counters();
    assert_eq!((k.command_polls, k.command_poll_ns), (0, 0));
    assert!(plant.core().has_fresh());
}

#[test]
fn a_controller_that_never_answers_inside_the_window_is_polled_for_only_every_eighth_tick() {
    use rtdrive_loop::plant_loop::{BACK_OFF_AFTER, PROBE_EVERY};
    // 1 kHz, a controller that does not answer (as one released by an offset answers only
    // after the window): every window of 50 µs ends empty.
    let n = 40;
    let plant = cycles(1000.0, n, 1_000_000_000, 50_000);
    let k = plant.core().counters();
    assert_eq!(k.command_poll_hits, 0);
    let probes = (n as u64 - u64::from(BACK_OFF_AFTER)) / u64::from(PROBE_EVERY);
    assert_eq!(k.command_polls, u64::from(BACK_OFF_AFTER) + probes, "{k:?}");
    assert!(
        k.command_poll_ns >= 12 * 50_000,
        "each window ran to its end: {k:?}"
    );
}
