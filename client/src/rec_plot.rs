//! `rtdrive plot FILE.mcap --out DIR`: the plots of `rtdrive sim --plot` / `rtdrive run --out`
//! from a recording alone.
//!
//! `run.png` (trajectory and inputs) is drawn by the same [`PlotRecorder`] from the rows the
//! recorded controller produced: the replay ([`crate::replay`]) re-runs the product's cycle on
//! the recorded states, which reproduces those rows bit for bit (the replay checks it against
//! the recorded commands and says so). The latency plots come from the timing recorded with
//! every command (`controller-wake_lateness`, `controller-compute`, `controller-state_age`,
//! `controller-cycle_end`) and, in a merged run or a plant's file, with every plant tick
//! (`plant-wake_lateness`; `plant-e2e`: state published → the command answering it received by
//! the plant; `plant-bus_rtt`, a hardware bridge's bus round trip), through the same 1 µs
//! histograms, names and `latency_plot::draw` as the `.hist` files of a run's `--out`. The
//! controller's plots count the cycles that sent a command (the run's histograms also count
//! the cycles of the offset release that found no new state and sent nothing).

use crate::plot::PlotRecorder;
use crate::replay::Prepared;
use crate::Outcome;
use anyhow::{Context, Result};
use clap::Args;
use rtdrive_control::sim::{EstimateRanges, Peaks, Row, RunSummary};
use rtdrive_record::{Record, RecordedMessage};
use rtdrive_rt::cycle::MeasureHistogram;
use std::path::PathBuf;

/// `rtdrive plot`.
#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// The recording (a controller's file, or a merged run).
    pub file: PathBuf,
    /// Where to write run.png and the latency plots.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// `rtdrive plot`.
pub fn run(args: &PlotArgs) -> Result<Outcome> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    // The latency histograms: the controller's from the timing recorded with every command,
    // the plant's from its ticks.
    let mut hists = [
        ("controller-wake_lateness", MeasureHistogram::new(10_000)?),
        ("controller-compute", MeasureHistogram::new(10_000)?),
        ("controller-state_age", MeasureHistogram::new(10_000)?),
        ("controller-cycle_end", MeasureHistogram::new(10_000)?),
        ("plant-wake_lateness", MeasureHistogram::new(10_000)?),
        ("plant-e2e", MeasureHistogram::new(10_000)?),
        ("plant-bus_rtt", MeasureHistogram::new(10_000)?),
    ];
    let mut on_message = |m: &RecordedMessage| match &m.record {
        Record::Command(c) => {
            let values = [
                u64::try_from(c.wake_lateness_ns).ok(),
                (c.compute_ns > 0).then_some(c.compute_ns),
                (c.state_age_ns != u64::MAX).then_some(c.state_age_ns),
                (c.cycle_end_ns > 0).then_some(c.cycle_end_ns),
            ];
            for ((_, h), v) in hists[..4].iter_mut().zip(values) {
                if let Some(v) = v {
                    h.record(v, c.cycle);
                }
            }
        }
        Record::PlantTick(t) => {
            let values = [
                t.wake_lateness_ns,
                (t.fresh && t.received_ns > 0).then_some(t.end_to_end_ns),
                t.bus_rtt_ns,
            ];
            for ((_, h), v) in hists[4..].iter_mut().zip(values) {
                if let Some(v) = v {
                    h.record(v, t.tick);
                }
            }
        }
        _ => {}
    };
    // run.png from the rows the replayed cycle produces, taken as they come (the plot
    // decimates): memory stays bounded however long the recording.
    let prepared = Prepared::open(&args.file, &[])
        .with_context(|| format!("cannot plot {}", args.file.display()))?;
    let setup = prepared.scenario.setup.clone();
    let mut plot = PlotRecorder::new(&setup);
    let mut peaks = Peaks::default();
    let mut switches = Vec::new();
    let (mut steps, mut saturated) = (0u64, 0u64);
    let mut last: Option<Row> = None;
    let mut estimate_range = EstimateRanges::default();
    let report = prepared
        .run(
            |r| {
                steps += 1;
                saturated += u64::from(r.saturated);
                peaks.update(r);
                if let Some(sw) = r.step.switch {
                    switches.push((r.t, sw));
                }
                last = Some(*r);
                estimate_range.update(&r.estimates);
                plot.record(r);
            },
            &mut on_message,
        )
        .with_context(|| format!("cannot plot {}", args.file.display()))?;
    let incomplete = crate::replay::incomplete(&report);
    if incomplete.is_none() && !report.exact() {
        eprintln!(
            "warning: the replay does not reproduce the recorded commands exactly (another build?); \
             run.png shows the recomputed rows"
        );
    }
    let summary = RunSummary {
        steps,
        final_time: last.map_or(0.0, |r| r.t),
        final_state: last.map_or(setup.initial_state, |r| r.state),
        final_error: last.map_or(f64::NAN, |r| r.step.error),
        estimates: last.map(|r| r.estimates).unwrap_or_default(),
        diverged_at: None,
        switches,
        peaks,
        saturated_steps: saturated,
        estimate_range,
        on_bounds: last.map(|r| r.step.on_bounds).unwrap_or_default(),
        final_measured: None,
        goals: Vec::new(),
    };
    let png = args.out.join("run.png");
    let mut warnings = std::collections::BTreeSet::new();
    if let Some(w) = plot
        .render(&png, &setup, &summary)
        .with_context(|| format!("cannot draw {}", png.display()))?
    {
        warnings.insert(w);
    }
    println!("{}: {steps} rows", png.display());

    for (name, h) in &hists {
        if h.summary().count == 0 {
            continue;
        }
        let hist = args.out.join(format!("{name}.hist"));
        let f = std::fs::File::create(&hist)
            .with_context(|| format!("cannot write {}", hist.display()))?;
        h.write_cyclictest(std::io::BufWriter::new(f))?;
        let png = hist.with_extension("png");
        let title = format!(
            "{} {name} ({} Hz, from {})",
            setup.name,
            crate::report::num(setup.rate_hz),
            args.file.display()
        );
        if let Some(w) = crate::latency_plot::draw(&hist, &png, &title)? {
            warnings.insert(w);
        }
        println!("{}: {} samples", png.display(), h.summary().count);
    }
    for w in warnings {
        eprintln!("warning: {w}");
    }
    // Drawn from what was readable; a damaged file or one with no cycle is still an error.
    if let Some(problem) = incomplete {
        eprintln!("error: {problem}");
        return Ok(Outcome::Failed);
    }
    Ok(Outcome::Success)
}
