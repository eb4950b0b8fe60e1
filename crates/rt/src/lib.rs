//! Real-time runtime pieces of rtdrive.
//!
//! # Overview
//!
//! * [`setup`] — real-time setup of the current thread/process
//!   (`SCHED_FIFO`, CPU affinity, `mlockall` + stack pre-fault, timer slack,
//!   `/dev/cpu_dma_latency`), each step reported as applied / failed / skipped.
//! * [`ticker`] — absolute-deadline periodic timer on `CLOCK_MONOTONIC` that
//!   never drifts and skips (rather than bursts) after stalls.
//! * [`cycle`] — the per-cycle [`CycleRecord`], a
//!   [`DeadlineMonitor`] and the non-RT
//!   [`CycleHistograms`] with HdrHistogram summaries,
//!   `.hgrm` files and cyclictest-style histograms.
//! * [`handoff`] — wait-free, allocation-free SPSC handoff of small `Copy`
//!   values from the RT thread to a non-RT thread.
//! * [`alloc_counter`] — a counting global allocator for tests that prove RT
//!   paths do not allocate.
//!
//! # Why
//!
//! A control loop is only real-time if its hot path never blocks on
//! anything but its own timer: no allocation, no locks, no logging, no page
//! faults. This crate splits every concern into an RT half that is
//! allocation- and syscall-minimal ([`ticker::Ticker::wait`],
//! [`handoff::Producer::push`], building a [`cycle::CycleRecord`]) and a
//! non-RT half that does the expensive work (histograms, files, formatting).
//! The target machine is a 2-vCPU VM without `PREEMPT_RT`, so everything
//! blocks in `clock_nanosleep` instead of spinning (spinning under
//! `SCHED_FIFO` triggers RT throttling), and the setup degrades gracefully
//! when privileges are missing, saying exactly what did and did not apply.
//!
//! # Example
//!
//! A 200 µs loop handing its cycle records to a statistics thread:
//!
//! ```
//! use rtdrive_rt::cycle::{CycleHistograms, CycleRecord, DeadlineMonitor, Measure};
//! use rtdrive_rt::handoff::Handoff;
//! use rtdrive_rt::ticker::{monotonic_now_ns, Ticker};
//!
//! let period_ns = 200_000;
//! let (mut tx, mut rx) = Handoff::<CycleRecord>::new(1024)?.split();
//!
//! let rt = std::thread::spawn(move || {
//!     // In a daemon: rtdrive_rt::setup::apply(&RtSettings::default()) here.
//!     let mut ticker = Ticker::new(period_ns, monotonic_now_ns() + period_ns).unwrap();
//!     let mut monitor = DeadlineMonitor::new(period_ns);
//!     for _ in 0..100 {
//!         let release = ticker.wait();
//!         let mut rec = CycleRecord::from_release(&release);
//!         let start = monotonic_now_ns();
//!         // ... control law ...
//!         let end = monotonic_now_ns();
//!         rec.set_compute(start, end);
//!         rec.set_cycle_end(end);
//!         monitor.classify(&mut rec);
//!         tx.push(rec); // never blocks; counts a drop if full
//!     }
//! });
//! rt.join().unwrap();
//!
//! let mut hist = CycleHistograms::new()?;
//! rx.drain_into(&mut hist);
//! assert_eq!(hist.counters().cycles + hist.counters().dropped_records, 100);
//! println!("wake lateness: {}", hist.summary(Measure::WakeLateness));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod alloc_counter;
pub mod cycle;
pub mod handoff;
pub mod rt_alloc;
pub mod setup;
pub mod ticker;

pub use cycle::{CycleHistograms, CycleRecord, DeadlineMonitor, HistogramSummary};
pub use handoff::{Consumer, Handoff, Producer};
pub use setup::{apply, RtReport, RtSettings, RtStep, StepOutcome};
pub use ticker::{monotonic_now_ns, thread_cpu_s, Release, Ticker};
