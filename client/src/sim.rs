//! `rtdrive sim`: runs a scenario offline, as fast as the machine allows, with no IPC and no
//! real-time loop, and reports what happened (text or JSON), optionally with a CSV of every
//! control period, a PNG plot and the final estimates as the scenario's `[estimate]` table
//! (`--estimates`, written as the controller daemon writes `estimates.toml`).
//!
//! This is the reference a real-time run is compared with: the same controller, plant and order
//! of operations ([`rtdrive_control::sim::run`]), so a difference points at timing, not at math.

use crate::plot::PlotRecorder;
use crate::report::Report;
use crate::{BadConfig, Outcome};
use anyhow::{Context, Result};
use clap::Args;
use rtdrive_config::calibration::{Calibration, CalibrationReport};
use rtdrive_edge::files::write_calibration;
use rtdrive_record::csv::CsvRecorder;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Simulate a scenario offline and report the outcome.
///
/// Runs the scenario's controller against the simulated plant, period by period, as fast as it
/// runs. Prints a summary (final pose and error, input peaks, parameter estimates and whether
/// each is physical, mode switches); warnings go to stderr. A run that diverges is reported,
/// its outputs are still written, and the exit code is 1.
#[derive(Debug, Args)]
#[command(after_long_help = crate::EXIT_CODES_HELP)]
pub struct SimArgs {
    /// Scenario file (TOML), e.g. config/tracking-bounded-torque.toml.
    #[arg(value_name = "CONFIG")]
    pub config: PathBuf,

    /// Override a value of the scenario: a dotted key and a TOML value (a bare word is a string),
    /// e.g. `--set rate_hz=100`, `--set gains.kb=[1,2]`, `--set variant=native`. Repeatable;
    /// applied in order.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,

    /// Write every control period to this CSV file (header first).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,

    /// Print the report as one JSON object on stdout instead of the text summary.
    #[arg(long)]
    pub json: bool,

    /// Draw the trajectory and the inputs over time into this PNG file.
    #[arg(long, value_name = "FILE.png", value_parser = png_path)]
    pub plot: Option<PathBuf>,

    /// Write the final estimates into this file as an `[estimate]` table that can replace the
    /// scenario's own (physical estimates only; the others are named, with the reason, in a
    /// comment). For the adaptive laws only; `rtdrive run --out DIR` writes DIR/estimates.toml.
    #[arg(long, value_name = "FILE.toml")]
    pub estimates: Option<PathBuf>,
}

fn png_path(s: &str) -> Result<PathBuf, String> {
    let path = PathBuf::from(s);
    match path.extension() {
        Some(e) if e.eq_ignore_ascii_case("png") => Ok(path),
        _ => Err("the plot is a PNG image: the file name must end in .png".into()),
    }
}

pub fn run(args: &SimArgs) -> Result<Outcome> {
    let loaded = rtdrive_config::load_with_overrides(&args.config, &args.overrides)?;
    let setup = &loaded.setup;
    for w in &setup.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(path) = &args.estimates {
        if setup.controller.estimates().named().next().is_none() {
            return Err(BadConfig(format!(
                "--estimates: law {} estimates no parameters: there is no [estimate] table to write",
                setup.law.as_str()
            ))
            .into());
        }
        ensure_writable(path)?;
    }

    let mut csv = args
        .csv
        .as_deref()
        .map(|path| {
            CsvRecorder::create(path, setup)
                .with_context(|| format!("cannot write {}", path.display()))
        })
        .transpose()?;
    let mut plot = match &args.plot {
        Some(path) => {
            ensure_writable(path)?;
            Some(PlotRecorder::new(setup))
        }
        None => None,
    };

    let summary = rtdrive_control::sim::run(setup, |row| {
        if let Some(c) = &mut csv {
            c.record(row);
        }
        if let Some(p) = &mut plot {
            p.record(row);
        }
    });

    if let (Some(c), Some(path)) = (csv, &args.csv) {
        c.finish()
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let (Some(p), Some(path)) = (plot, &args.plot) {
        let drawn = p.render(path, setup, &summary);
        if let Some(w) = drawn.with_context(|| format!("cannot draw {}", path.display()))? {
            eprintln!("warning: {w}");
        }
    }

    let mut report = Report::new(setup, &summary);
    let calibration = Calibration::new(
        &loaded.scenario,
        &loaded.source,
        &summary.estimates,
        summary.steps,
    )
    .with_on_bounds(setup, &summary.on_bounds);
    if calibration.has_estimates() {
        let file = match &args.estimates {
            Some(path) => {
                write_calibration(path, &calibration)
                    .with_context(|| format!("cannot write {}", path.display()))?;
                Some(path.display().to_string())
            }
            None => None,
        };
        report.calibration = Some(CalibrationReport {
            file,
            error: None,
            calibration,
        });
    }
    let mut stdout = std::io::stdout().lock();
    if args.json {
        report.write_json(&mut stdout)
    } else {
        report.write_text(&mut stdout).and_then(|()| {
            report.write_calibration(&mut stdout, "is not written (--estimates FILE writes it)")
        })
    }
    .and_then(|()| stdout.flush())
    .context("cannot write to stdout")?;

    match summary.diverged_at {
        None => Ok(Outcome::Success),
        Some(t) => {
            eprintln!(
                "error: diverged at t = {t:.2} s (rate_hz = {}): the sampled loop is unstable at this rate; \
                 hint: raise rate_hz",
                setup.rate_hz
            );
            Ok(Outcome::Failed)
        }
    }
}

/// Fails early, before a long run, if the output file cannot be created.
fn ensure_writable(path: &Path) -> Result<()> {
    std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
