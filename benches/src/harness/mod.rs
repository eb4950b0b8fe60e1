//! `rtdrive bench`: the latency benchmark suite, stage by stage.
//!
//! # Overview
//!
//! For each rate (default 1, 2, 5 and 10 kHz), on the same two cores (plant and ping side on
//! CPU 0, controller, timer and pong side on CPU 1) with the product's real-time settings, these
//! contenders ([`Contender`]):
//!
//! 1. **timer baseline** — `rtdrive-bench-peer --role timer`: a cyclictest-equivalent loop at
//!    the controller's period and release times, wake-up lateness only: the machine's limit;
//! 2. **cyclictest** — the reference tool with the same interval, priority and core, if
//!    installed (else "cyclictest not installed");
//! 3. **product** — `rtdrive run … --clock realtime --service-set controller.release=MODE`: the
//!    real daemons over iceoryx2, once per release mode (`--release-modes`, default
//!    `on_state,offset`; stage ids `product`, `product-offset`; `on_state_block`, id
//!    `product-block`, also turns both poll windows off);
//! 4. **loop over UDS / UDP** (and iceoryx2 through the bench peers with
//!    `--transports uds,udp,iceoryx2`) — the product's loop code, law, plant, payloads and
//!    wake-up strategy over another transport, the controller role with `--release MODE`
//!    (ids `uds`, `uds-offset`, …).
//!
//! The contenders of a rate run **interleaved in short rounds** (`--round-s`, default 2 s):
//! round 1 of every contender, back to back, then round 2, …, until each has run its stage
//! length. Each round writes its own files (`DIR/<rate>hz/<stage>/round-<k>/`); the rounds of
//! a contender are then merged exactly ([`crate::rounds`]: the raw HdrHistograms added) into
//! `DIR/<rate>hz/<stage>/`. A VM stall or another process's burst lasts seconds at most, so it
//! now hits every contender of a round instead of one whole stage; the steal time and the other
//! processes' CPU of every round are kept (`Stage::rounds`).
//!
//! Then, once (the cost does not depend on the loop rate), **raw one-way IPC cost**: ping-pong
//! over iceoryx2, UDS and UDP, each with a spinning receiver (`SCHED_OTHER`) and with a blocking
//! one (`SCHED_FIFO`: blocking receive for sockets, listener wake-ups for iceoryx2).
//!
//! Each stage runs in its own processes, which write `.json`/`.hgrm`/`.hist` files under
//! `--out DIR/<rate>hz/<stage>/` (ping-pong: `DIR/pingpong/<stage>/`); the harness reads them
//! back ([`crate::files`]), prints the tables and ratios ([`crate::report`]), and writes
//! `summary.json`, `machine.json`, `report.txt`, `report.md` and the PNG plots
//! (`DIR/plots/`).
//!
//! # Why one command
//!
//! Ratios are only honest between numbers taken on the same machine, cores, kernel state and
//! settings, seconds apart (hence the rounds: back-to-back 30 s stages put a whole stage on
//! one side of a stall). One invocation that runs every contender back to back — and puts
//! the machine's own timer floor next to them — is what makes "product ÷ timer" and
//! "iceoryx2 ÷ UDS" meaningful. Stages that cannot run (no cyclictest, a daemon that fails) are
//! reported as such, never silently left out.
//!
//! # Layout
//!
//! [`run`] reads as its phases (prepare `--out` and the machine description, each rate's
//! interleaved rounds, ping-pong, the report and its files); the parts it calls live in one
//! file each: `args` (command line and [`Plan`]), `process` (starting and waiting for a stage's
//! processes), `stages` (the stage runners), `contender` (what runs in each round), `rows`
//! (files to table rows), `merge` (rounds to a stage), `cpu` (CPU accounting, waiting for
//! quiet), `output` (scenario copy, plots, JSON) and `error`.

mod args;
mod contender;
mod cpu;
mod error;
mod merge;
mod output;
mod process;
mod rows;
mod stages;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rtdrive_config::service::ServiceConfig;

use crate::clock::period_ns;
use crate::machine::Machine;
use crate::product::Launcher;
use crate::report::{goals, BenchReport, PingPong, RateResult, Ratios, Stage};
use contender::run_round;
use cpu::{measured, wait_for_quiet};
use error::io_at;
use merge::merge_rounds;
use output::{plots, scenario_path, write_json};
use stages::pingpong_stage;

pub use args::{BenchArgs, Plan, StageKind};
pub use contender::{contenders, Contender};
pub use cpu::{DISTURBED_PCT, QUIET_WAIT};
pub use error::HarnessError;
pub use process::wait_timeout;
pub use rows::{controller_misses, plant_misses, LOOP_KEYS};
pub use stages::PINGPONG;

/// Core of the plant (and of the ping side of ping-pong).
pub const PLANT_CPU: usize = 0;
/// Core of the controller, of the timer baseline and of cyclictest (and of the pong side).
pub const CONTROLLER_CPU: usize = 1;
/// How far in the future each stage starts, so both processes are set up in time.
pub const START_LEAD: Duration = Duration::from_millis(500);
/// 1 µs buckets of the `.hist` files the harness's own processes write (10 ms, enough for the
/// VM stalls of the reference machine).
pub const BUCKETS: usize = 10_000;
/// Ping-pong round trips discarded at the start of each stage.
pub const WARMUP_ROUND_TRIPS: u64 = 1_000;

/// Everything the stage runners share.
struct Ctx {
    out: PathBuf,
    peer: PathBuf,
    scenario: PathBuf,
    serial: u32,
    /// Short directory for socket paths (at most 108 bytes with the file name).
    sock_root: PathBuf,
}

impl Ctx {
    fn next_id(&mut self) -> u32 {
        self.serial += 1;
        self.serial
    }

    fn rel(&self, p: &Path) -> PathBuf {
        p.strip_prefix(&self.out).unwrap_or(p).to_path_buf()
    }
}

/// Runs the whole benchmark; prints progress to stderr and the report to stdout, writes every
/// file under `--out`, and returns the report. A stage that fails is reported (and listed in
/// [`BenchReport::missing_cells`]), not an error.
pub fn run(args: &BenchArgs) -> Result<BenchReport, HarnessError> {
    let t0 = Instant::now();
    let plan = Plan::from_args(args)?;
    let (mut ctx, launcher) = prepare(args)?;
    let mut machine = describe_machine();
    let stressor = start_load(args, &mut machine)?;
    write_json(&ctx.out.join("machine.json"), &machine)?;

    // Under --load the cores are busy on purpose: no waiting for quiet.
    let quiet_wait = if args.load {
        Duration::ZERO
    } else {
        Duration::from_secs_f64(args.quiet_wait)
    };
    let contenders = contenders(args);
    let mut progress = Progress::new(args, &plan, contenders.len());
    let result = run_rates(
        &mut ctx,
        args,
        &plan,
        &launcher,
        &contenders,
        quiet_wait,
        &mut progress,
    )
    .and_then(|rates| {
        let pingpong = run_pingpong(&mut ctx, args, &plan, quiet_wait, &mut progress)?;
        Ok((rates, pingpong))
    });
    if let Some(s) = stressor {
        s.stop();
    }
    let _ = std::fs::remove_dir_all(&ctx.sock_root);
    let (rates, pingpong) = result?;

    let mut report = assemble_report(args, t0, &ctx, &launcher, machine, rates, pingpong);
    write_report(&mut report, args, t0, &ctx.out)?;
    Ok(report)
}

/// Creates `--out` and the socket directory, and finds the peer binary, the scenario and the
/// product's launcher.
fn prepare(args: &BenchArgs) -> Result<(Ctx, Result<Launcher, String>), HarnessError> {
    std::fs::create_dir_all(&args.out).map_err(io_at(&args.out))?;
    let out = std::fs::canonicalize(&args.out).map_err(io_at(&args.out))?;
    let peer =
        rtdrive_edge::bins::locate("bench peer", "rtdrive-bench-peer", args.bin_dir.as_deref())
            .map_err(|e| HarnessError::MissingBinary(e.to_string()))?;
    let scenario = scenario_path(args, &out)?;
    let launcher = Launcher::find(args.bin_dir.as_deref());
    let sock_root = std::env::temp_dir().join(format!("rtdb-{}", std::process::id()));
    std::fs::create_dir_all(&sock_root).map_err(io_at(&sock_root))?;
    let ctx = Ctx {
        out,
        peer,
        scenario,
        serial: 0,
        sock_root,
    };
    Ok((ctx, launcher))
}

/// The machine description: the tools found, the cores of each role and the real-time
/// settings the stages ask for.
fn describe_machine() -> Machine {
    let mut machine = Machine::collect();
    if let Some(p) = crate::cyclictest::find() {
        let v = crate::cyclictest::version(&p).unwrap_or_else(|| "installed".into());
        machine.tools.insert("cyclictest".into(), v);
    }
    if crate::load::find_stress_ng().is_some() {
        machine.tools.insert("stress-ng".into(), "installed".into());
    }
    machine.cores.insert("plant".into(), PLANT_CPU);
    machine.cores.insert("controller".into(), CONTROLLER_CPU);
    machine
        .cores
        .insert("timer baseline".into(), CONTROLLER_CPU);
    machine.cores.insert("cyclictest".into(), CONTROLLER_CPU);
    machine.cores.insert("ping".into(), PLANT_CPU);
    machine.cores.insert("pong".into(), CONTROLLER_CPU);
    let svc = ServiceConfig::default();
    machine.rt_settings = serde_json::json!({
        "source": "ServiceConfig::default() (the daemons' built-in service settings)",
        "controller": svc.controller.rt,
        "plant": svc.plant.rt,
        "spinning_pingpong": "the same with SCHED_OTHER instead of SCHED_FIFO",
    });
    if !machine.root {
        eprintln!("rtdrive bench: warning: not root: SCHED_FIFO, mlockall and cpu_dma_latency will likely fail (each stage reports what applied)");
    }
    machine
}

/// Starts the stressor under `--load` and records in `machine` what load runs.
fn start_load(
    args: &BenchArgs,
    machine: &mut Machine,
) -> Result<Option<crate::load::Stressor>, HarnessError> {
    Ok(if args.load {
        let s = crate::load::Stressor::start(&[PLANT_CPU, CONTROLLER_CPU])
            .map_err(io_at(Path::new("stress-ng")))?;
        machine.load = s.description();
        Some(s)
    } else {
        machine.load = "none started by the harness".into();
        None
    })
}

/// The `[done/total]` progress lines on stderr, one per round or ping-pong stage.
struct Progress {
    done: usize,
    total: usize,
}

impl Progress {
    fn new(args: &BenchArgs, plan: &Plan, contenders: usize) -> Progress {
        let total = plan
            .rates
            .iter()
            .map(|&(_, dur)| plan.rounds(dur).0 * contenders)
            .sum::<usize>()
            + if args.skip.contains(&StageKind::Pingpong) {
                0
            } else {
                PINGPONG.len()
            };
        Progress { done: 0, total }
    }

    fn step(&mut self, what: &str, secs: f64) {
        self.done += 1;
        eprintln!(
            "rtdrive bench: [{}/{}] {what} ({secs:.2} s)",
            self.done, self.total
        );
    }
}

/// Runs each rate's contenders interleaved in rounds and merges each contender's rounds into
/// its stage.
fn run_rates(
    ctx: &mut Ctx,
    args: &BenchArgs,
    plan: &Plan,
    launcher: &Result<Launcher, String>,
    contenders: &[Contender],
    quiet_wait: Duration,
    progress: &mut Progress,
) -> Result<Vec<RateResult>, HarnessError> {
    let mut rates = Vec::new();
    for &(rate, dur) in &plan.rates {
        let group = format!("{rate}hz");
        let (n, len) = plan.rounds(dur);
        for c in contenders {
            // Old results of the same stage would be read as new ones.
            let _ = std::fs::remove_dir_all(ctx.out.join(&group).join(c.id()));
        }
        let mut per: Vec<Vec<Stage>> = vec![Vec::new(); contenders.len()];
        for k in 0..n {
            // Once per round, not per contender: every contender of a round runs under the
            // same conditions, back to back.
            let waited = if quiet_wait.is_zero() {
                0.0
            } else {
                wait_for_quiet(quiet_wait)
            };
            for (i, &c) in contenders.iter().enumerate() {
                if per[i].first().is_some_and(|s| s.skipped) {
                    continue;
                }
                progress.step(
                    &format!("{rate} Hz round {}/{n}: {}", k + 1, c.label()),
                    len,
                );
                let mut st = measured(Duration::ZERO, || {
                    run_round(ctx, &group, c, k, launcher, args, rate, len)
                })?;
                if i == 0 {
                    st.waited_for_quiet_s = waited;
                }
                if st.status != "ok" && !st.skipped {
                    eprintln!(
                        "rtdrive bench:   {group} {} round {k}: {}",
                        st.id, st.status
                    );
                }
                per[i].push(st);
            }
        }
        let mut stages = Vec::new();
        for (c, rounds) in contenders.iter().zip(per) {
            let st = merge_rounds(ctx, &group, *c, rate, rounds)?;
            if st.status != "ok" && !st.skipped {
                eprintln!("rtdrive bench:   {} {}: {}", group, st.id, st.status);
            }
            stages.push(st);
        }
        rates.push(RateResult {
            rate_hz: rate,
            period_ns: period_ns(rate),
            duration_s: dur,
            rounds: n,
            round_s: len,
            stages,
            ratios: Ratios::default(),
        });
    }
    Ok(rates)
}

/// Runs the ping-pong stages (unless `--skip pingpong`).
fn run_pingpong(
    ctx: &mut Ctx,
    args: &BenchArgs,
    plan: &Plan,
    quiet_wait: Duration,
    progress: &mut Progress,
) -> Result<PingPong, HarnessError> {
    let mut pingpong = PingPong {
        duration_s: plan.pingpong_s,
        warmup: WARMUP_ROUND_TRIPS,
        stages: Vec::new(),
    };
    if !args.skip.contains(&StageKind::Pingpong) {
        for (kind, wait) in PINGPONG {
            progress.step(
                &format!("ping-pong {} {}", kind.name(), wait.name()),
                plan.pingpong_s,
            );
            let st = measured(quiet_wait, || {
                pingpong_stage(ctx, kind, wait, plan.pingpong_s)
            })?;
            if st.status != "ok" {
                eprintln!("rtdrive bench:   pingpong {}: {}", st.id, st.status);
            }
            pingpong.stages.push(st);
        }
    }
    Ok(pingpong)
}

/// The report of the measured stages: ratios, the settings in force per stage, goals, missing
/// cells and the disturbed-stage note.
fn assemble_report(
    args: &BenchArgs,
    t0: Instant,
    ctx: &Ctx,
    launcher: &Result<Launcher, String>,
    mut machine: Machine,
    mut rates: Vec<RateResult>,
    pingpong: PingPong,
) -> BenchReport {
    for r in &mut rates {
        r.ratios = Ratios::compute(&r.stages, &pingpong.stages, r.period_ns);
        for st in &r.stages {
            for (role, t) in &st.rt {
                machine.rt_in_force.insert(
                    format!("{}hz/{}/{role}", r.rate_hz, st.id),
                    serde_json::Value::String(t.clone()),
                );
            }
        }
    }
    for st in &pingpong.stages {
        for (role, t) in &st.rt {
            machine.rt_in_force.insert(
                format!("pingpong/{}/{role}", st.id),
                serde_json::Value::String(t.clone()),
            );
        }
    }
    let goals = goals(&rates, &pingpong, args.load, args.quick);
    let mut report = BenchReport {
        unit: "ns",
        command: std::env::args().collect::<Vec<_>>().join(" "),
        started_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0)
            .saturating_sub(t0.elapsed().as_secs()),
        wall_time_s: 0.0,
        scenario: ctx.scenario.display().to_string(),
        launcher: match launcher {
            Ok(l) => l.describe(),
            Err(e) => format!("none: {e}"),
        },
        machine,
        rates,
        pingpong,
        goals,
        missing_cells: Vec::new(),
        notes: Vec::new(),
    };
    report.missing_cells = report.find_missing_cells();
    if let Some(n) = report.disturbed_note(DISTURBED_PCT).filter(|_| !args.load) {
        eprintln!("rtdrive bench: warning: {n}");
        report.notes.push(n);
    }
    report
}

/// Draws the plots (unless `--no-plots`), then writes `machine.json`, `summary.json`,
/// `report.txt` and `report.md` and prints the report.
fn write_report(
    report: &mut BenchReport,
    args: &BenchArgs,
    t0: Instant,
    out: &Path,
) -> Result<(), HarnessError> {
    if !args.no_plots {
        report.notes.extend(plots(report, out));
        if let Err(why) = rtdrive_plot::load_font() {
            report.notes.push(format!(
                "{why}: the plots have no text (install fonts-dejavu-core or set RTDRIVE_FONT)"
            ));
        }
    }
    report.wall_time_s = t0.elapsed().as_secs_f64();
    write_json(&out.join("machine.json"), &report.machine)?;
    write_json(&out.join("summary.json"), &*report)?;
    let text = report.text();
    std::fs::write(out.join("report.txt"), &text).map_err(io_at(&out.join("report.txt")))?;
    std::fs::write(out.join("report.md"), report.markdown())
        .map_err(io_at(&out.join("report.md")))?;
    println!("{text}");
    eprintln!("rtdrive bench: results in {}", out.display());
    Ok(())
}
