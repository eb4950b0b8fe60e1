//! The results of a benchmark run: tables, ratios, goals, `summary.json`.
//!
//! # Overview
//!
//! * [`BenchReport`] holds everything measured: per rate ([`RateResult`]) the stages in order
//!   (timer baseline, cyclictest, product, comparison loops), each a [`Stage`] of [`Row`]s (one
//!   per measure: count, min, p50, p90, p99, p99.9, p99.99, max, misses), the [`Ratios`]; the
//!   rate-independent ping-pong stages; the [`Goal`]s; the machine.
//! * [`BenchReport::text`] / [`BenchReport::markdown`] render the tables (µs);
//!   `summary.json` is the report serialised (values in ns).
//! * [`BenchReport::missing_cells`] lists every expected cell or ratio that has no value —
//!   empty for a complete run (the smoke test checks it).
//!
//! # Why
//!
//! The ratios are the point: "product p99 ÷ timer p99" says how much the product adds to what
//! the machine cannot avoid; "product end-to-end p99 ÷ UDS end-to-end p99" says what iceoryx2
//! buys in the whole loop; "iceoryx2 one-way ÷ UDS one-way" says what it buys per message. All
//! come from the same invocation on the same cores, so they can be divided. Every ratio is
//! `product ÷ other`: below 1 means the product is faster.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;

use rtdrive_rt::HistogramSummary;
use serde::Serialize;

use crate::machine::Machine;
use crate::stats::{fmt_ratio, fmt_us, ratio, us};

/// One measure of one stage.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Table label, e.g. `wake_lateness`, `plant wake_lateness`.
    pub measure: String,
    /// JSON key, e.g. `wake_lateness`, `plant_wake_lateness`, `e2e`, `oneway`.
    pub key: String,
    /// The distribution, ns.
    pub summary: HistogramSummary,
    /// Misses that belong to this measure's side (see `misses_of`).
    pub misses: u64,
    /// What `misses` counts.
    pub misses_of: String,
    /// `.hgrm` file, relative to the output directory.
    pub hgrm: Option<PathBuf>,
    /// `.hist` file, relative to the output directory.
    pub hist: Option<PathBuf>,
}

/// One stage (a timer baseline, a loop, a ping-pong…).
#[derive(Debug, Clone, Serialize, Default)]
pub struct Stage {
    /// `timer`, `cyclictest`, `product`, `uds`, `udp`, `iceoryx2`, or a ping-pong id such as
    /// `iceoryx2-spin`.
    pub id: String,
    /// Table label.
    pub label: String,
    /// `ok`, `skipped: …` or `failed: …`.
    pub status: String,
    /// Whether the stage was skipped on purpose (not a failure; its cells are not expected).
    pub skipped: bool,
    /// Directory of its files, relative to the output directory.
    pub dir: PathBuf,
    /// Command line(s) run.
    pub commands: Vec<String>,
    /// Its rows.
    pub rows: Vec<Row>,
    /// Counters of its processes (`role.name`).
    pub counters: BTreeMap<String, u64>,
    /// What each measuring thread had in force (`role` → text).
    pub rt: BTreeMap<String, String>,
    /// Row keys a complete stage has.
    pub expected: Vec<String>,
    /// How busy the two cores were during the stage (busy includes the stage itself).
    pub cpu: Vec<crate::machine::CpuUse>,
    /// CPU time of *other* processes during the stage (cores busy minus the stage's own
    /// processes), % of both cores.
    pub others_cpu_pct: Option<f64>,
    /// Seconds waited before the stage for the cores to be quiet.
    pub waited_for_quiet_s: f64,
    /// The rounds the stage was merged from (interleaved with the other contenders), with the
    /// CPU use and steal time of each.
    pub rounds: Vec<RoundUse>,
}

/// One round of a stage: where its files are and how busy the cores were meanwhile.
#[derive(Debug, Clone, Serialize, Default)]
pub struct RoundUse {
    /// Round index (0-based; round k of every contender of a rate ran back to back).
    pub round: usize,
    /// Directory of the round's files, relative to the output directory.
    pub dir: PathBuf,
    /// Busy and steal share of each core during the round (from `/proc/stat`).
    pub cpu: Vec<crate::machine::CpuUse>,
    /// CPU time of other processes during the round, % of both cores.
    pub others_cpu_pct: Option<f64>,
    /// `ok` or why not.
    pub status: String,
}

impl Stage {
    /// The row with `key`.
    pub fn row(&self, key: &str) -> Option<&Row> {
        self.rows.iter().find(|r| r.key == key)
    }

    /// A quantile (`p50`, `p99`, `p999`, …) of row `key`.
    pub fn value(&self, key: &str, q: &str) -> Option<u64> {
        self.row(key)
            .filter(|r| r.summary.count > 0)
            .and_then(|r| crate::stats::at(&r.summary, q))
    }
}

/// The ratios of one rate: each `product ÷ other` (below 1: the product is faster).
#[derive(Debug, Clone, Copy, Serialize, Default, PartialEq)]
pub struct Ratios {
    /// Product controller wake-up lateness p99 ÷ timer baseline p99.
    pub wake_p99_vs_timer: Option<f64>,
    /// The same at p99.9.
    pub wake_p999_vs_timer: Option<f64>,
    /// Product end-to-end (state published → command received by the plant) p99 ÷ the UDS
    /// loop's.
    pub e2e_p99_vs_uds: Option<f64>,
    /// The same at p99.9.
    pub e2e_p999_vs_uds: Option<f64>,
    /// Product end-to-end p99 ÷ the UDP loop's.
    pub e2e_p99_vs_udp: Option<f64>,
    /// iceoryx2 one-way p50 ÷ UDS one-way p50, both with spinning receivers (data cost).
    pub oneway_p50_vs_uds: Option<f64>,
    /// iceoryx2 one-way p50 (spinning) ÷ UDS one-way p50 with a blocking receive.
    pub oneway_p50_vs_uds_block: Option<f64>,
    /// iceoryx2 one-way p50 with listener wake-ups ÷ UDS one-way p50 with a blocking receive.
    pub oneway_block_p50_vs_uds_block: Option<f64>,
    /// Our timer baseline p99 ÷ cyclictest's p99 (a check of the baseline, not of the product).
    pub timer_p99_vs_cyclictest: Option<f64>,
    /// Product end-to-end p50 ÷ the UDS loop's, both released by the state (`on_state`).
    pub e2e_p50_on_state_vs_uds_on_state: Option<f64>,
    /// The same at p99.
    pub e2e_p99_on_state_vs_uds_on_state: Option<f64>,
    /// Product end-to-end p50, released by the state ÷ released by the offset timer.
    pub e2e_p50_on_state_vs_offset: Option<f64>,
    /// The same at p99.
    pub e2e_p99_on_state_vs_offset: Option<f64>,
    /// Product end-to-end p50, released by the state, as a fraction of the period.
    pub e2e_p50_on_state_of_period: Option<f64>,
    /// The same at p99.
    pub e2e_p99_on_state_of_period: Option<f64>,
    /// Product end-to-end p50, released by the state with its poll windows ÷ without them
    /// (`on_state_block`: every wait blocks); present when that mode ran.
    pub e2e_p50_on_state_vs_block: Option<f64>,
    /// The same at p99.
    pub e2e_p99_on_state_vs_block: Option<f64>,
}

impl Ratios {
    /// Required keys of `summary.json` and their values.
    pub fn required(&self) -> [(&'static str, Option<f64>); 10] {
        [
            ("wake_p99_vs_timer", self.wake_p99_vs_timer),
            ("wake_p999_vs_timer", self.wake_p999_vs_timer),
            ("e2e_p99_vs_uds", self.e2e_p99_vs_uds),
            ("oneway_p50_vs_uds", self.oneway_p50_vs_uds),
            (
                "e2e_p50_on_state_vs_uds_on_state",
                self.e2e_p50_on_state_vs_uds_on_state,
            ),
            (
                "e2e_p99_on_state_vs_uds_on_state",
                self.e2e_p99_on_state_vs_uds_on_state,
            ),
            (
                "e2e_p50_on_state_vs_offset",
                self.e2e_p50_on_state_vs_offset,
            ),
            (
                "e2e_p99_on_state_vs_offset",
                self.e2e_p99_on_state_vs_offset,
            ),
            (
                "e2e_p50_on_state_of_period",
                self.e2e_p50_on_state_of_period,
            ),
            (
                "e2e_p99_on_state_of_period",
                self.e2e_p99_on_state_of_period,
            ),
        ]
    }

    /// The stages a required ratio needs (`product` and `uds` are the state-released ones).
    pub fn depends_on(key: &str) -> &'static [&'static str] {
        match key {
            "e2e_p99_vs_uds"
            | "e2e_p50_on_state_vs_uds_on_state"
            | "e2e_p99_on_state_vs_uds_on_state" => &["product", "uds"],
            "e2e_p50_on_state_vs_offset" | "e2e_p99_on_state_vs_offset" => {
                &["product", "product-offset"]
            }
            "e2e_p50_on_state_of_period" | "e2e_p99_on_state_of_period" => &["product"],
            "oneway_p50_vs_uds" => &["iceoryx2-spin", "uds-spin"],
            _ => &["product", "timer"],
        }
    }

    /// Computes the ratios from the stages of one rate (period `period_ns`) and the ping-pong
    /// stages.
    pub fn compute(stages: &[Stage], pingpong: &[Stage], period_ns: u64) -> Ratios {
        let get = |list: &[Stage], id: &str, key: &str, q: &str| {
            list.iter()
                .find(|s| s.id == id)
                .and_then(|s| s.value(key, q))
        };
        let st = |id: &str, key: &str, q: &str| get(stages, id, key, q);
        let pp = |id: &str, q: &str| get(pingpong, id, "oneway", q);
        Ratios {
            wake_p99_vs_timer: ratio(
                st("product", "wake_lateness", "p99"),
                st("timer", "wake_lateness", "p99"),
            ),
            wake_p999_vs_timer: ratio(
                st("product", "wake_lateness", "p999"),
                st("timer", "wake_lateness", "p999"),
            ),
            e2e_p99_vs_uds: ratio(st("product", "e2e", "p99"), st("uds", "e2e", "p99")),
            e2e_p999_vs_uds: ratio(st("product", "e2e", "p999"), st("uds", "e2e", "p999")),
            e2e_p99_vs_udp: ratio(st("product", "e2e", "p99"), st("udp", "e2e", "p99")),
            oneway_p50_vs_uds: ratio(pp("iceoryx2-spin", "p50"), pp("uds-spin", "p50")),
            oneway_p50_vs_uds_block: ratio(pp("iceoryx2-spin", "p50"), pp("uds-block", "p50")),
            oneway_block_p50_vs_uds_block: ratio(
                pp("iceoryx2-block", "p50"),
                pp("uds-block", "p50"),
            ),
            timer_p99_vs_cyclictest: ratio(
                st("timer", "wake_lateness", "p99"),
                st("cyclictest", "wake_lateness", "p99"),
            ),
            e2e_p50_on_state_vs_uds_on_state: ratio(
                st("product", "e2e", "p50"),
                st("uds", "e2e", "p50"),
            ),
            e2e_p99_on_state_vs_uds_on_state: ratio(
                st("product", "e2e", "p99"),
                st("uds", "e2e", "p99"),
            ),
            e2e_p50_on_state_vs_offset: ratio(
                st("product", "e2e", "p50"),
                st("product-offset", "e2e", "p50"),
            ),
            e2e_p99_on_state_vs_offset: ratio(
                st("product", "e2e", "p99"),
                st("product-offset", "e2e", "p99"),
            ),
            e2e_p50_on_state_of_period: ratio(st("product", "e2e", "p50"), Some(period_ns)),
            e2e_p99_on_state_of_period: ratio(st("product", "e2e", "p99"), Some(period_ns)),
            e2e_p50_on_state_vs_block: ratio(
                st("product", "e2e", "p50"),
                st("product-block", "e2e", "p50"),
            ),
            e2e_p99_on_state_vs_block: ratio(
                st("product", "e2e", "p99"),
                st("product-block", "e2e", "p99"),
            ),
        }
    }

    pub fn lines(&self) -> Vec<(&'static str, Option<f64>)> {
        vec![
            (
                "product wake-up lateness p99   / timer baseline p99",
                self.wake_p99_vs_timer,
            ),
            (
                "product wake-up lateness p99.9 / timer baseline p99.9",
                self.wake_p999_vs_timer,
            ),
            (
                "product end-to-end p99   / UDS loop end-to-end p99",
                self.e2e_p99_vs_uds,
            ),
            (
                "product end-to-end p99.9 / UDS loop end-to-end p99.9",
                self.e2e_p999_vs_uds,
            ),
            (
                "product end-to-end p99   / UDP loop end-to-end p99",
                self.e2e_p99_vs_udp,
            ),
            (
                "iceoryx2 one-way p50 / UDS one-way p50 (both spinning)",
                self.oneway_p50_vs_uds,
            ),
            (
                "iceoryx2 one-way p50 (spinning) / UDS one-way p50 (blocking)",
                self.oneway_p50_vs_uds_block,
            ),
            (
                "iceoryx2 one-way p50 (listener) / UDS one-way p50 (blocking)",
                self.oneway_block_p50_vs_uds_block,
            ),
            (
                "timer baseline p99 / cyclictest p99 (check of the baseline)",
                self.timer_p99_vs_cyclictest,
            ),
            (
                "product e2e p50, on_state / UDS loop e2e p50, on_state",
                self.e2e_p50_on_state_vs_uds_on_state,
            ),
            (
                "product e2e p99, on_state / UDS loop e2e p99, on_state",
                self.e2e_p99_on_state_vs_uds_on_state,
            ),
            (
                "product e2e p50, on_state / product e2e p50, offset",
                self.e2e_p50_on_state_vs_offset,
            ),
            (
                "product e2e p99, on_state / product e2e p99, offset",
                self.e2e_p99_on_state_vs_offset,
            ),
            (
                "product e2e p50, on_state / period",
                self.e2e_p50_on_state_of_period,
            ),
            (
                "product e2e p99, on_state / period",
                self.e2e_p99_on_state_of_period,
            ),
            (
                "product e2e p50, on_state / on_state without poll windows",
                self.e2e_p50_on_state_vs_block,
            ),
            (
                "product e2e p99, on_state / on_state without poll windows",
                self.e2e_p99_on_state_vs_block,
            ),
        ]
    }
}

/// The stages of one rate.
#[derive(Debug, Clone, Serialize)]
pub struct RateResult {
    /// Loop rate.
    pub rate_hz: f64,
    /// `round(1e9 / rate)`.
    pub period_ns: u64,
    /// Length of each stage (all its rounds).
    pub duration_s: f64,
    /// Rounds each stage was run in, interleaved with the other contenders.
    pub rounds: usize,
    /// Length of one round.
    pub round_s: f64,
    /// Stages in run order.
    pub stages: Vec<Stage>,
    /// Ratios (see [`Ratios`]).
    pub ratios: Ratios,
}

impl RateResult {
    /// The stage `id`.
    pub fn stage(&self, id: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.id == id)
    }
}

/// The rate-independent ping-pong stages.
#[derive(Debug, Clone, Serialize, Default)]
pub struct PingPong {
    /// Length of each stage.
    pub duration_s: f64,
    /// Round trips discarded at the start of each.
    pub warmup: u64,
    /// Stages in run order.
    pub stages: Vec<Stage>,
}

/// One goal, measured.
#[derive(Debug, Clone, Serialize)]
pub struct Goal {
    /// The goal as stated.
    pub goal: String,
    /// The target.
    pub target: String,
    /// What was measured.
    pub measured: String,
    /// Met, not met, or not evaluable (`None`).
    pub met: Option<bool>,
    /// Conditions or caveats.
    pub note: String,
}

/// Everything one `rtdrive bench` measured.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Units of every latency value in this file.
    pub unit: &'static str,
    /// The command line.
    pub command: String,
    /// Seconds since the epoch at the start.
    pub started_unix_s: u64,
    /// Wall time of the whole run.
    pub wall_time_s: f64,
    /// The scenario of the loops.
    pub scenario: String,
    /// How the product was started.
    pub launcher: String,
    /// The machine.
    pub machine: Machine,
    /// Per rate.
    pub rates: Vec<RateResult>,
    /// Ping-pong.
    pub pingpong: PingPong,
    /// Goals, measured.
    pub goals: Vec<Goal>,
    /// Cells without a value (empty when complete).
    pub missing_cells: Vec<String>,
    /// Warnings about the outputs (a plot that failed, no font).
    pub notes: Vec<String>,
}

const HEADER: [&str; 10] = [
    "count", "min", "p50", "p90", "p99", "p99.9", "p99.99", "max", "misses", "",
];

fn cells(r: &Row) -> [String; 9] {
    let s = &r.summary;
    [
        s.count.to_string(),
        fmt_us(s.min),
        fmt_us(s.p50),
        fmt_us(s.p90),
        fmt_us(s.p99),
        fmt_us(s.p999),
        fmt_us(s.p9999),
        fmt_us(s.max),
        r.misses.to_string(),
    ]
}

fn text_table(out: &mut String, stages: &[Stage]) {
    let _ = write!(out, "  {:<34} {:<20}", "stage", "measure");
    for h in &HEADER[..9] {
        let _ = write!(out, " {h:>8}");
    }
    out.push('\n');
    for st in stages {
        if st.rows.is_empty() {
            let _ = writeln!(out, "  {:<34} {}", st.label, st.status);
            continue;
        }
        for (i, r) in st.rows.iter().enumerate() {
            let label = if i == 0 { st.label.as_str() } else { "" };
            let _ = write!(out, "  {label:<34} {:<20}", r.measure);
            for c in cells(r) {
                let _ = write!(out, " {c:>8}");
            }
            out.push('\n');
        }
        if st.status != "ok" {
            let _ = writeln!(out, "  {:<34} ({})", "", st.status);
        }
    }
}

/// `timer 2/3% (steal 0.0/0.1%)`-style summary of each stage's CPU use.
fn cpu_line(stages: &[Stage]) -> String {
    let parts: Vec<String> = stages
        .iter()
        .filter(|s| !s.cpu.is_empty() && !s.skipped)
        .map(|s| {
            let busy: Vec<String> = s.cpu.iter().map(|c| format!("{:.0}", c.busy_pct)).collect();
            let steal: Vec<String> = s
                .cpu
                .iter()
                .map(|c| format!("{:.1}", c.steal_pct))
                .collect();
            let mut others = s
                .others_cpu_pct
                .map(|o| format!(", others {o:.1}%"))
                .unwrap_or_default();
            if s.waited_for_quiet_s >= 1.0 {
                others.push_str(&format!(", waited {:.0} s for quiet", s.waited_for_quiet_s));
            }
            format!(
                "{} {}% (steal {}%{others})",
                s.id,
                busy.join("/"),
                steal.join("/")
            )
        })
        .collect();
    parts.join(", ")
}

/// Steal time of each round: the largest share of CPU 0 and of CPU 1 the hypervisor took
/// during any contender's run of that round (`/proc/stat`), and the other processes' CPU.
fn steal_line(stages: &[Stage]) -> String {
    let rounds = stages.iter().map(|s| s.rounds.len()).max().unwrap_or(0);
    let mut parts = Vec::new();
    for k in 0..rounds {
        let mut steal = [0.0f64; 2];
        let mut others = 0.0f64;
        for st in stages {
            if let Some(r) = st.rounds.get(k) {
                for c in &r.cpu {
                    if let Some(x) = steal.get_mut(c.cpu) {
                        *x = x.max(c.steal_pct);
                    }
                }
                others = others.max(r.others_cpu_pct.unwrap_or(0.0));
            }
        }
        parts.push(format!(
            "{}: {:.1}/{:.1}% ({:.0}%)",
            k + 1,
            steal[0],
            steal[1],
            others
        ));
    }
    format!(
        "steal per round, CPU 0/1, max over the contenders (others' CPU): {}",
        parts.join(", ")
    )
}

fn md_table(out: &mut String, stages: &[Stage]) {
    out.push_str(
        "| stage | measure | count | min | p50 | p90 | p99 | p99.9 | p99.99 | max | misses |\n",
    );
    out.push_str("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
    for st in stages {
        if st.rows.is_empty() {
            let _ = writeln!(out, "| {} | {} | | | | | | | | | |", st.label, st.status);
            continue;
        }
        for (i, r) in st.rows.iter().enumerate() {
            let label = if i == 0 { st.label.as_str() } else { "" };
            let _ = write!(out, "| {label} | {} |", r.measure);
            for c in cells(r) {
                let _ = write!(out, " {c} |");
            }
            out.push('\n');
        }
    }
}

impl BenchReport {
    /// Every stage, with the group it belongs to (`1000 Hz`, `ping-pong`).
    pub fn all_stages(&self) -> Vec<(String, &Stage)> {
        let mut v: Vec<(String, &Stage)> = Vec::new();
        for r in &self.rates {
            v.extend(r.stages.iter().map(|s| (format!("{} Hz", r.rate_hz), s)));
        }
        v.extend(
            self.pingpong
                .stages
                .iter()
                .map(|s| ("ping-pong".to_string(), s)),
        );
        v
    }

    /// A warning naming the stages during which other processes used more than `pct` % of the
    /// two cores, if any.
    pub fn disturbed_note(&self, pct: f64) -> Option<String> {
        let hits: Vec<String> = self
            .all_stages()
            .iter()
            .filter_map(|(g, s)| {
                s.others_cpu_pct
                    .filter(|o| *o > pct)
                    .map(|o| format!("{g} {} ({o:.0}%)", s.id))
            })
            .collect();
        (!hits.is_empty()).then(|| {
            format!(
                "other processes used more than {pct}% of the two cores during: {}; their numbers \
                 include that interference (re-run on a quiet machine)",
                hits.join(", ")
            )
        })
    }

    /// Lists cells and required ratios without a value.
    pub fn find_missing_cells(&self) -> Vec<String> {
        let mut missing = Vec::new();
        let check = |missing: &mut Vec<String>, prefix: &str, st: &Stage| {
            if st.skipped {
                return;
            }
            for key in &st.expected {
                match st.row(key) {
                    Some(r) if r.summary.count > 0 => {}
                    Some(_) => missing.push(format!("{prefix} / {} / {key}: no samples", st.id)),
                    None => missing.push(format!("{prefix} / {} / {key}: {}", st.id, st.status)),
                }
            }
        };
        for r in &self.rates {
            let prefix = format!("{} Hz", r.rate_hz);
            for st in &r.stages {
                check(&mut missing, &prefix, st);
            }
            for (k, v) in r.ratios.required() {
                // A ratio whose stages were not requested (--skip, --transports) is not missing.
                let requested =
                    |list: &[Stage], id: &str| list.iter().any(|s| s.id == id && !s.skipped);
                let deps_run = Ratios::depends_on(k).iter().all(|id| {
                    if id.ends_with("-spin") {
                        requested(&self.pingpong.stages, id)
                    } else {
                        requested(&r.stages, id)
                    }
                });
                if v.is_none() && deps_run {
                    missing.push(format!("{prefix} / ratios / {k}"));
                }
            }
        }
        for st in &self.pingpong.stages {
            check(&mut missing, "ping-pong", st);
        }
        missing
    }

    /// The text report (what `rtdrive bench` prints).
    pub fn text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "rtdrive bench: {}", self.command);
        let _ = writeln!(s, "\nMachine:");
        s.push_str(&self.machine.text());
        let _ = writeln!(
            s,
            "  {:<18} {}\n  {:<18} {}",
            "scenario", self.scenario, "product launcher", self.launcher
        );
        // What the measuring threads verifiably had in force, grouped.
        let mut groups: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for (k, v) in &self.machine.rt_in_force {
            if let Some(t) = v.as_str() {
                groups.entry(t).or_default().push(k.as_str());
            }
        }
        if !groups.is_empty() {
            let _ = writeln!(
                s,
                "  RT in force (per measuring thread, from sched_getscheduler & co.):"
            );
            for (t, who) in groups {
                let _ = writeln!(s, "    {t}: {} threads (e.g. {})", who.len(), who[0]);
            }
        }
        let _ = writeln!(
            s,
            "\nValues in microseconds. misses: controller rows: deadline misses + skipped periods; \
             plant rows: periods without a fresh command (late commands and skipped ticks \
             included); timer: wake-ups later than a period + skipped periods; cyclictest: \
             wake-ups a period or more late; ping-pong: lost replies."
        );
        for r in &self.rates {
            let _ = writeln!(
                s,
                "\n== {} Hz (period {} us), {} s per stage in {} interleaved rounds of {:.2} s",
                r.rate_hz,
                us(r.period_ns),
                r.duration_s,
                r.rounds,
                r.round_s
            );
            text_table(&mut s, &r.stages);
            let _ = writeln!(
                s,
                "  CPU 0/1 busy during each stage (the stage included; mean of its rounds): {}",
                cpu_line(&r.stages)
            );
            let _ = writeln!(s, "  {}", steal_line(&r.stages));
            let _ = writeln!(
                s,
                "  ratios (product / other; below 1 the product is faster):"
            );
            for (label, v) in r.ratios.lines() {
                let _ = writeln!(s, "    {label:<64} {}", fmt_ratio(v));
            }
        }
        let _ = writeln!(
            s,
            "\n== Raw one-way IPC cost: ping-pong, one-way = round trip / 2, {} s per stage, \
             first {} round trips discarded",
            self.pingpong.duration_s, self.pingpong.warmup
        );
        text_table(&mut s, &self.pingpong.stages);
        let cpu = cpu_line(&self.pingpong.stages);
        if !cpu.is_empty() {
            let _ = writeln!(s, "  CPU 0/1 busy during each stage: {cpu}");
        }
        let _ = writeln!(s, "\n== Goals");
        for g in &self.goals {
            let verdict = match g.met {
                Some(true) => "MET",
                Some(false) => "NOT MET",
                None => "n/a",
            };
            let _ = writeln!(
                s,
                "  [{verdict:<7}] {}: measured {} (target {}){}",
                g.goal,
                g.measured,
                g.target,
                if g.note.is_empty() {
                    String::new()
                } else {
                    format!("; {}", g.note)
                }
            );
        }
        for n in &self.notes {
            let _ = writeln!(s, "\nnote: {n}");
        }
        if !self.missing_cells.is_empty() {
            let _ = writeln!(s, "\nMissing values:");
            for m in &self.missing_cells {
                let _ = writeln!(s, "  {m}");
            }
        }
        let _ = writeln!(s, "\nwall time {:.0} s", self.wall_time_s);
        s
    }

    /// The same tables in Markdown (for BENCHMARKS.md).
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "Command: `{}`\n", self.command);
        for r in &self.rates {
            let _ = writeln!(
                s,
                "### {} Hz (period {} µs, {} s per stage in {} interleaved rounds of {:.2} s)\n",
                r.rate_hz,
                us(r.period_ns),
                r.duration_s,
                r.rounds,
                r.round_s
            );
            md_table(&mut s, &r.stages);
            let _ = writeln!(
                s,
                "\nCPU 0/1 busy during each stage (the stage included): {}",
                cpu_line(&r.stages)
            );
            let _ = writeln!(s, "\n{}", steal_line(&r.stages));
            let _ = writeln!(s, "\n| ratio (product ÷ other) | value |\n| --- | ---: |");
            for (label, v) in r.ratios.lines() {
                let _ = writeln!(s, "| {label} | {} |", fmt_ratio(v));
            }
            s.push('\n');
        }
        let _ = writeln!(
            s,
            "### Raw one-way IPC cost (ping-pong, one-way = round trip / 2, {} s per stage)\n",
            self.pingpong.duration_s
        );
        md_table(&mut s, &self.pingpong.stages);
        let _ = writeln!(s, "\n### Goals\n\n| goal | target | measured | verdict | note |\n| --- | --- | --- | --- | --- |");
        for g in &self.goals {
            let verdict = match g.met {
                Some(true) => "met",
                Some(false) => "**not met**",
                None => "n/a",
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {verdict} | {} |",
                g.goal, g.target, g.measured, g.note
            );
        }
        s
    }
}

/// Product misses of one rate: (controller deadline misses + skipped periods, controller
/// periods, plant periods without a fresh command, plant periods).
pub fn product_misses(r: &RateResult) -> Option<(u64, u64, u64, u64)> {
    let p = r.stage("product")?;
    let c = |k: &str| p.counters.get(k).copied().unwrap_or(0);
    if p.rows.is_empty() {
        return None;
    }
    let ctl_skipped = c("controller.records.skipped_periods");
    Some((
        c("controller.misses") + ctl_skipped,
        c("controller.cycles").max(c("controller.records.cycles")) + ctl_skipped,
        c("plant.missing_commands"),
        c("plant.periods").max(c("plant.commands") + c("plant.missing_commands")),
    ))
}

/// The goals, measured against this run.
pub fn goals(rates: &[RateResult], pingpong: &PingPong, load: bool, quick: bool) -> Vec<Goal> {
    let mut g = Vec::new();
    let conditions = if quick {
        "quick run (1 s per stage): indicative only".to_string()
    } else {
        String::new()
    };
    for r in rates {
        for (label, v) in [
            ("p99", r.ratios.wake_p99_vs_timer),
            ("p99.9", r.ratios.wake_p999_vs_timer),
        ] {
            g.push(Goal {
                goal: format!(
                    "product wake-up lateness within 1.1x of the timer baseline at {label}, {} Hz",
                    r.rate_hz
                ),
                target: "<= 1.10".into(),
                measured: fmt_ratio(v),
                met: v.map(|v| v <= 1.1),
                note: conditions.clone(),
            });
        }
    }
    let pp = |id: &str| {
        pingpong
            .stages
            .iter()
            .find(|s| s.id == id)
            .and_then(|s| s.value("oneway", "p50"))
    };
    let iox = pp("iceoryx2-spin");
    g.push(Goal {
        goal: "iceoryx2 one-way data cost at p50, spinning receiver".into(),
        target: "< 1 us".into(),
        measured: iox
            .map(|v| format!("{} us", fmt_us(v)))
            .unwrap_or_else(|| "n/a".into()),
        met: iox.map(|v| v < 1_000),
        note: conditions.clone(),
    });
    let r_spin = ratio(iox, pp("uds-spin"));
    let r_block = ratio(iox, pp("uds-block"));
    g.push(Goal {
        goal: "iceoryx2 at least 3x cheaper than UDS at p50 (one-way, both spinning)".into(),
        target: "ratio <= 0.33".into(),
        measured: format!(
            "{} (vs blocking UDS: {})",
            fmt_ratio(r_spin),
            fmt_ratio(r_block)
        ),
        met: r_spin.map(|v| v <= 1.0 / 3.0),
        note: conditions.clone(),
    });
    if let Some(r) = rates.iter().find(|r| r.rate_hz == 1000.0) {
        let m = product_misses(r);
        let dma = r
            .stage("product")
            .map(|s| s.rt.values().all(|t| t.contains("cpu_dma_latency 0 us")))
            .unwrap_or(false);
        let mut note = Vec::new();
        if r.duration_s < 30.0 {
            note.push(format!("stage was {} s, not 30 s", r.duration_s));
        }
        if load {
            note.push("run under --load, not a quiet machine".into());
        }
        if !dma {
            note.push("cpu_dma_latency not verified at 0 for every daemon".into());
        }
        let evaluable = note.is_empty();
        g.push(Goal {
            goal: "zero misses at 1 kHz over 30 s (product), quiet machine, cpu_dma_latency 0"
                .into(),
            target: "0".into(),
            measured: match m {
                Some((cm, cc, pm, pt)) => format!(
                    "{} (controller {cm} of {cc} periods, plant {pm} of {pt} periods)",
                    cm + pm
                ),
                None => "n/a".into(),
            },
            met: m.filter(|_| evaluable).map(|(cm, _, pm, _)| cm + pm == 0),
            note: note.join("; "),
        });
    }
    let mut best: Option<f64> = None;
    let mut per_rate = Vec::new();
    for r in rates {
        if let Some((cm, cc, pm, pt)) = product_misses(r) {
            let frac = (cm as f64 / cc.max(1) as f64).max(pm as f64 / pt.max(1) as f64);
            per_rate.push(format!("{} Hz: {:.3}%", r.rate_hz, frac * 100.0));
            if frac < 0.001 {
                best = Some(best.map_or(r.rate_hz, |b: f64| b.max(r.rate_hz)));
            }
        }
    }
    on_state_goals(&mut g, rates, &conditions);
    g.push(Goal {
        goal: "highest rate with under 0.1% misses (product)".into(),
        target: "report".into(),
        measured: match best {
            Some(b) => format!("{b} Hz ({})", per_rate.join(", ")),
            None => format!("none of the rates run ({})", per_rate.join(", ")),
        },
        met: None,
        note: conditions,
    });
    g
}

/// Share of the timer baseline's periods it missed (late beyond a period or skipped).
fn timer_miss_fraction(r: &RateResult) -> Option<f64> {
    let t = r.stage("timer").filter(|t| !t.rows.is_empty())?;
    let c = |k: &str| t.counters.get(k).copied().unwrap_or(0);
    let periods = c("releases") + c("skipped_periods");
    Some(c("misses") as f64 / periods.max(1) as f64)
}

/// The goals of the state-released controller (acting on the state as it arrives).
fn on_state_goals(g: &mut Vec<Goal>, rates: &[RateResult], conditions: &str) {
    let us_of = |v: Option<u64>| {
        v.map(|v| format!("{} us", fmt_us(v)))
            .unwrap_or_else(|| "n/a".into())
    };
    if let Some(r) = rates.iter().find(|r| r.rate_hz == 1000.0) {
        let e2e = |q: &str| r.stage("product").and_then(|s| s.value("e2e", q));
        for (q, limit_us) in [("p50", 25u64), ("p99", 80)] {
            let v = e2e(q);
            g.push(Goal {
                goal: format!("product end-to-end {q}, on_state, 1000 Hz"),
                target: format!("<= {limit_us} us"),
                measured: us_of(v),
                met: v.map(|v| v <= limit_us * 1_000),
                note: conditions.to_string(),
            });
        }
    }
    for r in rates {
        for (label, v, limit) in [
            (
                "product e2e p50 / UDS loop e2e p50, both on_state",
                r.ratios.e2e_p50_on_state_vs_uds_on_state,
                1.0,
            ),
            (
                "product e2e p99 / UDS loop e2e p99, both on_state",
                r.ratios.e2e_p99_on_state_vs_uds_on_state,
                1.1,
            ),
            (
                "product e2e p99, on_state / offset",
                r.ratios.e2e_p99_on_state_vs_offset,
                0.3,
            ),
        ] {
            g.push(Goal {
                goal: format!("{label}, {} Hz", r.rate_hz),
                target: format!("<= {limit:.2}"),
                measured: fmt_ratio(v),
                met: v.map(|v| v <= limit),
                note: conditions.to_string(),
            });
        }
    }
    if let Some(r) = rates.iter().find(|r| r.rate_hz == 10_000.0) {
        let frac = r.ratios.e2e_p99_on_state_of_period;
        let product = product_misses(r).map(|(cm, cc, pm, pt)| {
            (cm as f64 / cc.max(1) as f64).max(pm as f64 / pt.max(1) as f64)
        });
        let timer = timer_miss_fraction(r);
        let pct = |v: Option<f64>| {
            v.map(|v| format!("{:.3}%", v * 100.0))
                .unwrap_or_else(|| "n/a".into())
        };
        g.push(Goal {
            goal: "product e2e p99, on_state, 10000 Hz, within half the period, misses no worse \
                   than the timer baseline's"
                .into(),
            target: "p99 <= 0.50 of the period; misses <= timer baseline's".into(),
            measured: format!(
                "{} of the period; misses {} (timer baseline {})",
                fmt_ratio(frac),
                pct(product),
                pct(timer)
            ),
            met: match (frac, product, timer) {
                (Some(f), Some(p), Some(t)) => Some(f <= 0.5 && p <= t),
                _ => None,
            },
            note: conditions.to_string(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(key: &str, p50: u64, p99: u64, p999: u64) -> Row {
        Row {
            measure: key.into(),
            key: key.into(),
            summary: HistogramSummary {
                count: 10,
                min: 1,
                p50,
                p90: p50,
                p99,
                p999,
                p9999: p999,
                max: p999,
                mean: p50 as f64,
            },
            misses: 0,
            misses_of: String::new(),
            hgrm: None,
            hist: None,
        }
    }

    fn stage(id: &str, rows: Vec<Row>) -> Stage {
        Stage {
            id: id.into(),
            label: id.into(),
            status: "ok".into(),
            expected: rows.iter().map(|r| r.key.clone()).collect(),
            rows,
            ..Stage::default()
        }
    }

    #[test]
    fn ratios_are_product_over_other() {
        let stages = vec![
            stage("timer", vec![row("wake_lateness", 10, 40, 100)]),
            stage("cyclictest", vec![row("wake_lateness", 10, 50, 100)]),
            stage(
                "product",
                vec![row("wake_lateness", 10, 44, 90), row("e2e", 300, 600, 900)],
            ),
            stage("uds", vec![row("e2e", 300, 400, 1800)]),
        ];
        let pp = vec![
            stage("iceoryx2-spin", vec![row("oneway", 500, 900, 1000)]),
            stage("uds-spin", vec![row("oneway", 2000, 3000, 4000)]),
            stage("uds-block", vec![row("oneway", 8000, 9000, 9000)]),
        ];
        let r = Ratios::compute(&stages, &pp, 1_000_000);
        assert_eq!(r.wake_p99_vs_timer, Some(1.1));
        assert_eq!(r.wake_p999_vs_timer, Some(0.9));
        assert_eq!(r.e2e_p99_vs_uds, Some(1.5));
        assert_eq!(r.e2e_p999_vs_uds, Some(0.5));
        assert_eq!(r.oneway_p50_vs_uds, Some(0.25));
        assert_eq!(r.oneway_p50_vs_uds_block, Some(0.0625));
        assert_eq!(r.oneway_block_p50_vs_uds_block, None);
        assert_eq!(r.e2e_p99_vs_udp, None);
        assert_eq!(r.timer_p99_vs_cyclictest, Some(0.8));
        assert_eq!(r.e2e_p50_on_state_vs_uds_on_state, Some(1.0));
        assert_eq!(r.e2e_p99_on_state_vs_uds_on_state, Some(1.5));
        assert_eq!(r.e2e_p50_on_state_of_period, Some(0.0003));
        assert_eq!(r.e2e_p99_on_state_vs_offset, None);
    }

    #[test]
    fn missing_cells_are_listed_and_skips_are_not() {
        let mut cyc = stage("cyclictest", vec![]);
        cyc.expected = vec!["wake_lateness".into()];
        cyc.skipped = true;
        cyc.status = "skipped: cyclictest not installed".into();
        let mut product = stage("product", vec![row("wake_lateness", 1, 1, 1)]);
        product.expected.push("e2e".into());
        product.status = "failed: plant.json missing".into();
        let report = BenchReport {
            unit: "ns",
            command: String::new(),
            started_unix_s: 0,
            wall_time_s: 0.0,
            scenario: String::new(),
            launcher: String::new(),
            machine: Machine::default(),
            rates: vec![RateResult {
                rate_hz: 1000.0,
                period_ns: 1_000_000,
                duration_s: 1.0,
                rounds: 1,
                round_s: 1.0,
                stages: vec![
                    stage("timer", vec![row("wake_lateness", 1, 1, 1)]),
                    cyc,
                    product,
                ],
                ratios: Ratios::default(),
            }],
            pingpong: PingPong::default(),
            goals: vec![],
            missing_cells: vec![],
            notes: vec![],
        };
        let m = report.find_missing_cells();
        assert_eq!(m[0], "1000 Hz / product / e2e: failed: plant.json missing");
        // The product ran (failed): its two wake ratios and its two e2e fractions of the period
        // are missing; no UDS, offset stage or ping-pong was requested, so those ratios are not.
        assert_eq!(m.len(), 1 + 2 + 2, "{m:?}");
        assert!(report.text().contains("skipped: cyclictest not installed"));
        assert!(report.markdown().contains("| product | wake_lateness |"));
    }
}
