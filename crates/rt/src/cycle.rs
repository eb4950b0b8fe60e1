//! Per-cycle timing records (RT side) and their statistics (non-RT side).
//!
//! # Overview
//!
//! * [`CycleRecord`] — a 64-byte `Copy` struct the real-time loop fills once
//!   per cycle: release index, planned release, wake lateness, compute time,
//!   state age, response time (cycle end − planned release), end-to-end
//!   latency and [`CycleFlags`] (deadline miss, stale input, invalid input)
//!   plus the number of skipped periods.
//! * [`DeadlineMonitor`] — classifies a cycle as a deadline miss when its end
//!   passed `planned + deadline`, and tracks consecutive misses.
//! * [`CycleHistograms`] — one HdrHistogram per [`Measure`] plus a
//!   cyclictest-style 1 µs bucket histogram ([`MicrosBuckets`]) and event
//!   counters ([`CycleCounters`]). Produces [`HistogramSummary`]s, `.hgrm`
//!   percentile distribution files ([`write_hgrm`] / [`read_hgrm`]) and
//!   `cyclictest -h` style histograms ([`MicrosBuckets::write_cyclictest`]).
//!
//! # Why
//!
//! The RT thread must not format, log, allocate or take locks, so it only
//! builds a fixed-size record and hands it over (see [`crate::handoff`]). All
//! the expensive bookkeeping — histograms, percentiles, files — happens on a
//! non-RT thread. HdrHistogram gives constant-time recording with bounded
//! relative error (3 significant digits here) over 1 ns … 10 s, so tail
//! latencies (p99.99, max) are reported faithfully instead of being averaged
//! away. Values beyond 10 s are clamped to the maximum *and counted*, so a
//! saturated tail is visible rather than silently dropped. The 1 µs bucket
//! output lets the numbers be compared line by line with `cyclictest -h` runs
//! on the same machine.

mod buckets;
mod hgrm;

use std::fmt;

use hdrhistogram::Histogram;
use serde::Serialize;
use thiserror::Error;

use crate::ticker::Release;

pub use buckets::{
    bucket_quantile_us, quantile_rank, read_cyclictest, CyclictestHistogram, CyclictestReadError,
    MicrosBuckets,
};
pub use hdrhistogram::Histogram as HdrHistogram;
pub use hgrm::{read_hgrm, write_hgrm, Hgrm, HgrmOptions, HgrmReadError, HgrmRow, HgrmWriteError};

/// Bit flags of a [`CycleRecord`].
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CycleFlags(u8);

impl CycleFlags {
    /// No flag set.
    pub const NONE: Self = Self(0);
    /// The cycle ended after `planned + deadline`.
    pub const DEADLINE_MISS: Self = Self(1);
    /// The controller ran on an input older than its staleness limit.
    pub const STALE_INPUT: Self = Self(1 << 1);
    /// The input failed validation (NaN, out of range, bad sequence…).
    pub const INVALID_INPUT: Self = Self(1 << 2);

    const NAMES: [(Self, &'static str); 3] = [
        (Self::DEADLINE_MISS, "DEADLINE_MISS"),
        (Self::STALE_INPUT, "STALE_INPUT"),
        (Self::INVALID_INPUT, "INVALID_INPUT"),
    ];

    /// Raw bits.
    #[inline]
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Builds flags from raw bits, ignoring unknown bits.
    #[inline]
    pub const fn from_bits_truncate(bits: u8) -> Self {
        Self(bits & 0b111)
    }

    /// True if every flag of `other` is set in `self`.
    #[inline]
    pub const fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets the flags of `other`.
    #[inline]
    pub fn insert(&mut self, other: Self) {
        self.0 |= other.0;
    }

    /// Clears the flags of `other`.
    #[inline]
    pub fn remove(&mut self, other: Self) {
        self.0 &= !other.0;
    }

    /// True if no flag is set.
    #[inline]
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl std::ops::BitOr for CycleFlags {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

impl fmt::Debug for CycleFlags {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            return f.write_str("CycleFlags(NONE)");
        }
        f.write_str("CycleFlags(")?;
        let mut first = true;
        for (flag, name) in Self::NAMES {
            if self.contains(flag) {
                if !first {
                    f.write_str(" | ")?;
                }
                f.write_str(name)?;
                first = false;
            }
        }
        f.write_str(")")
    }
}

/// Timing record of one control cycle, built on the RT thread.
///
/// All times are `CLOCK_MONOTONIC` nanoseconds. Optional measures use the
/// sentinel [`CycleRecord::ABSENT`]; read them through
/// [`state_age_ns`](Self::state_age_ns) / [`end_to_end_ns`](Self::end_to_end_ns).
/// Building and updating a record never allocates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CycleRecord {
    /// Release index (see [`Release::index`]).
    pub index: u64,
    /// Planned release time.
    pub planned_ns: u64,
    /// Wake lateness: actual wake-up − planned release.
    pub wake_lateness_ns: u64,
    /// Time spent computing (e.g. the control law), end − start (saturating at `u32::MAX` ns,
    /// 4.3 s: a longer cycle is a miss by its response time anyway).
    pub compute_ns: u32,
    /// Age of the state/input used by this cycle, or [`Self::ABSENT`].
    pub state_age_ns: u64,
    /// Response time: cycle end − planned release.
    pub response_ns: u64,
    /// End-to-end latency (e.g. sensor sample → actuator command), or
    /// [`Self::ABSENT`].
    pub end_to_end_ns: u64,
    /// Round trip of this cycle's bus transaction (a hardware plant: request sent → last reply
    /// byte), or [`Self::ABSENT_U32`] (no bus, or no transaction this cycle).
    pub bus_rtt_ns: u32,
    /// Periods skipped just before this cycle (saturating from
    /// [`Release::skipped`]).
    pub skipped: u32,
    /// Deadline miss / stale input / invalid input.
    pub flags: CycleFlags,
}

impl CycleRecord {
    /// Sentinel for "no value" in optional fields.
    pub const ABSENT: u64 = u64::MAX;
    /// Sentinel for "no value" in the 32-bit optional fields.
    pub const ABSENT_U32: u32 = u32::MAX;

    /// A record with every measure zero/absent.
    pub const EMPTY: Self = Self {
        index: 0,
        planned_ns: 0,
        wake_lateness_ns: 0,
        compute_ns: 0,
        state_age_ns: Self::ABSENT,
        response_ns: 0,
        end_to_end_ns: Self::ABSENT,
        bus_rtt_ns: Self::ABSENT_U32,
        skipped: 0,
        flags: CycleFlags::NONE,
    };

    /// Starts a record from a ticker release (index, planned, lateness,
    /// skipped).
    #[inline]
    pub fn from_release(release: &Release) -> Self {
        Self {
            index: release.index,
            planned_ns: release.planned_ns,
            wake_lateness_ns: release.lateness_ns(),
            skipped: u32::try_from(release.skipped).unwrap_or(u32::MAX),
            ..Self::EMPTY
        }
    }

    /// Sets the compute time from two timestamps (saturating at 0).
    #[inline]
    pub fn set_compute(&mut self, start_ns: u64, end_ns: u64) {
        self.compute_ns = u32::try_from(end_ns.saturating_sub(start_ns)).unwrap_or(u32::MAX - 1);
    }

    /// Sets the bus round trip; `None` means absent (saturating below the sentinel).
    #[inline]
    pub fn set_bus_rtt_ns(&mut self, rtt_ns: Option<u64>) {
        self.bus_rtt_ns = match rtt_ns {
            Some(ns) => u32::try_from(ns).unwrap_or(u32::MAX - 1).min(u32::MAX - 1),
            None => Self::ABSENT_U32,
        };
    }

    /// The bus round trip, if there was one.
    #[inline]
    pub fn bus_rtt_ns(&self) -> Option<u64> {
        (self.bus_rtt_ns != Self::ABSENT_U32).then_some(u64::from(self.bus_rtt_ns))
    }

    /// Sets the response time from the cycle end timestamp (saturating).
    #[inline]
    pub fn set_cycle_end(&mut self, end_ns: u64) {
        self.response_ns = end_ns.saturating_sub(self.planned_ns);
    }

    /// Absolute cycle end time (`planned + response`).
    #[inline]
    pub fn cycle_end_ns(&self) -> u64 {
        self.planned_ns.saturating_add(self.response_ns)
    }

    /// Sets the state age; `None` (or a value equal to the sentinel) means
    /// absent.
    #[inline]
    pub fn set_state_age_ns(&mut self, age_ns: Option<u64>) {
        self.state_age_ns = age_ns.unwrap_or(Self::ABSENT);
    }

    /// The state age, if known.
    #[inline]
    pub fn state_age_ns(&self) -> Option<u64> {
        (self.state_age_ns != Self::ABSENT).then_some(self.state_age_ns)
    }

    /// Sets the end-to-end latency; `None` means absent.
    #[inline]
    pub fn set_end_to_end_ns(&mut self, e2e_ns: Option<u64>) {
        self.end_to_end_ns = e2e_ns.unwrap_or(Self::ABSENT);
    }

    /// The end-to-end latency, if known.
    #[inline]
    pub fn end_to_end_ns(&self) -> Option<u64> {
        (self.end_to_end_ns != Self::ABSENT).then_some(self.end_to_end_ns)
    }

    /// Marks the input of this cycle as stale.
    #[inline]
    pub fn mark_stale_input(&mut self) {
        self.flags.insert(CycleFlags::STALE_INPUT);
    }

    /// Marks the input of this cycle as invalid.
    #[inline]
    pub fn mark_invalid_input(&mut self) {
        self.flags.insert(CycleFlags::INVALID_INPUT);
    }

    /// True if the deadline-miss flag is set.
    #[inline]
    pub fn is_deadline_miss(&self) -> bool {
        self.flags.contains(CycleFlags::DEADLINE_MISS)
    }

    /// True if the stale-input flag is set.
    #[inline]
    pub fn is_stale_input(&self) -> bool {
        self.flags.contains(CycleFlags::STALE_INPUT)
    }

    /// True if the invalid-input flag is set.
    #[inline]
    pub fn is_invalid_input(&self) -> bool {
        self.flags.contains(CycleFlags::INVALID_INPUT)
    }
}

impl Default for CycleRecord {
    fn default() -> Self {
        Self::EMPTY
    }
}

/// Classifies cycles as deadline misses: a miss is a cycle whose end is
/// strictly after `planned + deadline_ns`.
///
/// Keeps a few counters (total and consecutive misses) so an RT loop can
/// trip a fault on N consecutive misses without any allocation.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadlineMonitor {
    deadline_ns: u64,
    misses: u64,
    consecutive: u64,
    max_consecutive: u64,
}

impl DeadlineMonitor {
    /// A monitor with a relative deadline (typically the period).
    pub const fn new(deadline_ns: u64) -> Self {
        Self {
            deadline_ns,
            misses: 0,
            consecutive: 0,
            max_consecutive: 0,
        }
    }

    /// The relative deadline in ns.
    #[inline]
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    /// Pure check: did a cycle released at `planned_ns` and ending at
    /// `end_ns` miss the deadline?
    #[inline]
    pub fn is_miss(&self, planned_ns: u64, end_ns: u64) -> bool {
        end_ns > planned_ns.saturating_add(self.deadline_ns)
    }

    /// Classifies a finished record (its `response_ns` must be set, see
    /// [`CycleRecord::set_cycle_end`]), sets or clears
    /// [`CycleFlags::DEADLINE_MISS`] and updates the counters. Returns true
    /// on a miss.
    #[inline]
    pub fn classify(&mut self, record: &mut CycleRecord) -> bool {
        let miss = record.response_ns > self.deadline_ns;
        if miss {
            record.flags.insert(CycleFlags::DEADLINE_MISS);
            self.misses = self.misses.saturating_add(1);
            self.consecutive = self.consecutive.saturating_add(1);
            self.max_consecutive = self.max_consecutive.max(self.consecutive);
        } else {
            record.flags.remove(CycleFlags::DEADLINE_MISS);
            self.consecutive = 0;
        }
        miss
    }

    /// Total misses classified so far.
    #[inline]
    pub fn misses(&self) -> u64 {
        self.misses
    }

    /// Misses in a row up to and including the last classified cycle.
    #[inline]
    pub fn consecutive_misses(&self) -> u64 {
        self.consecutive
    }

    /// Longest run of consecutive misses seen.
    #[inline]
    pub fn max_consecutive_misses(&self) -> u64 {
        self.max_consecutive
    }
}

/// The measures kept by [`CycleHistograms`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Measure {
    /// [`CycleRecord::wake_lateness_ns`] — what cyclictest measures.
    WakeLateness,
    /// [`CycleRecord::compute_ns`].
    Compute,
    /// [`CycleRecord::state_age_ns`] (only when present).
    StateAge,
    /// [`CycleRecord::response_ns`] (cycle end − planned release).
    Response,
    /// [`CycleRecord::end_to_end_ns`] (only when present).
    EndToEnd,
    /// [`CycleRecord::bus_rtt_ns`] (only when present: a hardware plant's bus).
    BusRoundTrip,
}

impl Measure {
    /// Every measure, in storage order.
    pub const ALL: [Measure; 6] = [
        Measure::WakeLateness,
        Measure::Compute,
        Measure::StateAge,
        Measure::Response,
        Measure::EndToEnd,
        Measure::BusRoundTrip,
    ];

    /// Stable snake_case name, handy for file names.
    pub fn name(self) -> &'static str {
        match self {
            Measure::WakeLateness => "wake_lateness",
            Measure::Compute => "compute",
            Measure::StateAge => "state_age",
            Measure::Response => "response",
            Measure::EndToEnd => "end_to_end",
            Measure::BusRoundTrip => "bus_rtt",
        }
    }

    fn slot(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Measure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Errors from creating histograms.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum HistogramError {
    /// HdrHistogram rejected the configuration.
    #[error("cannot create HdrHistogram: {0}")]
    Creation(#[from] hdrhistogram::CreationError),
    /// The 1 µs bucket count is out of range.
    #[error("bucket count {requested} out of range 1..={max}")]
    BucketCount {
        /// Requested number of buckets.
        requested: usize,
        /// Largest accepted number.
        max: usize,
    },
    /// Two histograms could not be added.
    #[error("cannot merge histograms: {0}")]
    Merge(String),
}

/// Latency distribution summary in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, Default)]
pub struct HistogramSummary {
    /// Recorded values.
    pub count: u64,
    /// Smallest value (0 when empty).
    pub min: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// 99.99th percentile.
    pub p9999: u64,
    /// Largest value (0 when empty).
    pub max: u64,
    /// Mean.
    pub mean: f64,
}

impl HistogramSummary {
    /// Summarises an HdrHistogram.
    pub fn of(hist: &Histogram<u64>) -> Self {
        if hist.is_empty() {
            return Self::default();
        }
        Self {
            count: hist.len(),
            min: hist.min(),
            p50: hist.value_at_quantile(0.5),
            p90: hist.value_at_quantile(0.9),
            p99: hist.value_at_quantile(0.99),
            p999: hist.value_at_quantile(0.999),
            p9999: hist.value_at_quantile(0.9999),
            max: hist.max(),
            mean: hist.mean(),
        }
    }
}

impl fmt::Display for HistogramSummary {
    /// One line in microseconds.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let us = |v: u64| v as f64 / 1_000.0;
        write!(
            f,
            "n={} min={:.3}us p50={:.3}us p90={:.3}us p99={:.3}us p99.9={:.3}us p99.99={:.3}us max={:.3}us mean={:.3}us",
            self.count,
            us(self.min),
            us(self.p50),
            us(self.p90),
            us(self.p99),
            us(self.p999),
            us(self.p9999),
            us(self.max),
            self.mean / 1_000.0
        )
    }
}

/// One measure: an HdrHistogram (ns, 3 significant digits, 1 ns … 10 s,
/// preallocated, saturating) plus a 1 µs bucket histogram.
#[derive(Debug, Clone)]
pub struct MeasureHistogram {
    hist: Histogram<u64>,
    saturated: u64,
    buckets: MicrosBuckets,
}

impl MeasureHistogram {
    /// Creates an empty measure with `bucket_count` 1 µs buckets.
    pub fn new(bucket_count: usize) -> Result<Self, HistogramError> {
        let mut hist = Histogram::new_with_bounds(
            CycleHistograms::LOWEST_NS,
            CycleHistograms::HIGHEST_NS,
            CycleHistograms::SIGNIFICANT_DIGITS,
        )?;
        hist.auto(false);
        Ok(Self {
            hist,
            saturated: 0,
            buckets: MicrosBuckets::new(bucket_count)?,
        })
    }

    /// Records one value. Values above 10 s are clamped to the maximum and
    /// counted in [`saturated`](Self::saturated). `cycle_index` is kept for
    /// bucket overflows (like cyclictest's "overflow at cycle number").
    pub fn record(&mut self, value_ns: u64, cycle_index: u64) {
        if value_ns > self.hist.high() {
            self.saturated = self.saturated.saturating_add(1);
        }
        self.hist.saturating_record(value_ns);
        self.buckets.record(value_ns, cycle_index);
    }

    /// Records `count` samples of `value_ns` (rebuilding a histogram from counted buckets;
    /// never on the real-time path: the buckets record one sample at a time).
    pub fn record_n(&mut self, value_ns: u64, count: u64) {
        for _ in 0..count {
            self.record(value_ns, 0);
        }
    }

    /// The underlying HdrHistogram.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }

    /// Values that exceeded the histogram range and were clamped.
    pub fn saturated(&self) -> u64 {
        self.saturated
    }

    /// The 1 µs bucket histogram.
    pub fn buckets(&self) -> &MicrosBuckets {
        &self.buckets
    }

    /// Count / min / percentiles / max / mean in ns.
    pub fn summary(&self) -> HistogramSummary {
        HistogramSummary::of(&self.hist)
    }

    /// Writes the `.hgrm` percentile distribution (see [`write_hgrm`]).
    pub fn write_hgrm<W: std::io::Write>(
        &self,
        out: W,
        options: &HgrmOptions,
    ) -> Result<(), HgrmWriteError> {
        write_hgrm(&self.hist, out, options)
    }

    /// Writes the cyclictest-style 1 µs histogram (see
    /// [`MicrosBuckets::write_cyclictest`]).
    pub fn write_cyclictest<W: std::io::Write>(&self, out: W) -> std::io::Result<()> {
        self.buckets.write_cyclictest(out)
    }

    /// Writes the raw HdrHistogram in its V2 binary encoding (the hdrhistogram crate's
    /// `V2Serializer`, uncompressed): every bucket count at full resolution, so histograms of
    /// several runs merge exactly ([`merge`](Self::merge) after [`read_hdr`]).
    pub fn write_hdr<W: std::io::Write>(&self, out: &mut W) -> std::io::Result<()> {
        hdrhistogram::serialization::Serializer::serialize(
            &mut hdrhistogram::serialization::V2Serializer::new(),
            &self.hist,
            out,
        )
        .map(|_| ())
        .map_err(|e| std::io::Error::other(format!("{e:?}")))
    }

    /// Adds another run's samples: its raw histogram (exact: same bounds and precision) and
    /// its 1 µs buckets.
    pub fn merge(
        &mut self,
        hist: &Histogram<u64>,
        buckets: &MicrosBuckets,
    ) -> Result<(), HistogramError> {
        self.hist
            .add(hist)
            .map_err(|e| HistogramError::Merge(format!("{e:?}")))?;
        self.buckets.merge(buckets);
        Ok(())
    }

    /// Clears all samples, keeping the allocation.
    pub fn reset(&mut self) {
        self.hist.reset();
        self.saturated = 0;
        self.buckets.reset();
    }
}

/// Reads a histogram written by [`MeasureHistogram::write_hdr`] (any HdrHistogram V2 or
/// V2-deflate encoding).
pub fn read_hdr<R: std::io::Read>(input: &mut R) -> std::io::Result<Histogram<u64>> {
    hdrhistogram::serialization::Deserializer::new()
        .deserialize(input)
        .map_err(|e| std::io::Error::other(format!("{e:?}")))
}

/// Event counters of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
pub struct CycleCounters {
    /// Cycle records received.
    pub cycles: u64,
    /// Records flagged [`CycleFlags::DEADLINE_MISS`].
    pub deadline_misses: u64,
    /// Records flagged [`CycleFlags::STALE_INPUT`].
    pub stale_inputs: u64,
    /// Records flagged [`CycleFlags::INVALID_INPUT`].
    pub invalid_inputs: u64,
    /// Sum of skipped periods.
    pub skipped_periods: u64,
    /// Records the RT side dropped because the handoff ring was full.
    pub dropped_records: u64,
    /// Values clamped to the histogram maximum, over all measures.
    pub saturated_values: u64,
}

/// JSON-friendly snapshot of a [`CycleHistograms`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleReport {
    /// Counters.
    pub counters: CycleCounters,
    /// Wake lateness summary (ns).
    pub wake_lateness: HistogramSummary,
    /// Compute time summary (ns).
    pub compute: HistogramSummary,
    /// State age summary (ns).
    pub state_age: HistogramSummary,
    /// Response time summary (ns).
    pub response: HistogramSummary,
    /// End-to-end latency summary (ns).
    pub end_to_end: HistogramSummary,
}

/// Non-RT statistics over [`CycleRecord`]s. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct CycleHistograms {
    measures: [MeasureHistogram; 6],
    counters: CycleCounters,
}

impl CycleHistograms {
    /// Lowest discernible value: 1 ns.
    pub const LOWEST_NS: u64 = 1;
    /// Highest trackable value: 10 s.
    pub const HIGHEST_NS: u64 = 10_000_000_000;
    /// Significant decimal digits kept.
    pub const SIGNIFICANT_DIGITS: u8 = 3;
    /// Default number of 1 µs buckets (covers 0 … 1 ms, one 1 kHz period).
    pub const DEFAULT_BUCKETS_US: usize = 1_000;

    /// Creates empty histograms with [`Self::DEFAULT_BUCKETS_US`] buckets.
    pub fn new() -> Result<Self, HistogramError> {
        Self::with_bucket_count(Self::DEFAULT_BUCKETS_US)
    }

    /// Creates empty histograms with `bucket_count` 1 µs buckets per measure.
    pub fn with_bucket_count(bucket_count: usize) -> Result<Self, HistogramError> {
        Ok(Self {
            measures: [
                MeasureHistogram::new(bucket_count)?,
                MeasureHistogram::new(bucket_count)?,
                MeasureHistogram::new(bucket_count)?,
                MeasureHistogram::new(bucket_count)?,
                MeasureHistogram::new(bucket_count)?,
                MeasureHistogram::new(bucket_count)?,
            ],
            counters: CycleCounters::default(),
        })
    }

    /// Records every measure and flag of one cycle.
    pub fn record(&mut self, rec: &CycleRecord) {
        let c = &mut self.counters;
        c.cycles += 1;
        c.deadline_misses += u64::from(rec.is_deadline_miss());
        c.stale_inputs += u64::from(rec.is_stale_input());
        c.invalid_inputs += u64::from(rec.is_invalid_input());
        c.skipped_periods += u64::from(rec.skipped);
        let idx = rec.index;
        self.record_value(Measure::WakeLateness, rec.wake_lateness_ns, idx);
        self.record_value(Measure::Compute, u64::from(rec.compute_ns), idx);
        if let Some(age) = rec.state_age_ns() {
            self.record_value(Measure::StateAge, age, idx);
        }
        self.record_value(Measure::Response, rec.response_ns, idx);
        if let Some(e2e) = rec.end_to_end_ns() {
            self.record_value(Measure::EndToEnd, e2e, idx);
        }
        if let Some(rtt) = rec.bus_rtt_ns() {
            self.record_value(Measure::BusRoundTrip, rtt, idx);
        }
    }

    /// Records a single value into one measure (no counters touched except
    /// saturation).
    pub fn record_value(&mut self, measure: Measure, value_ns: u64, cycle_index: u64) {
        let m = &mut self.measures[measure.slot()];
        let before = m.saturated();
        m.record(value_ns, cycle_index);
        self.counters.saturated_values += m.saturated() - before;
    }

    /// Sets the dropped-records counter (the handoff keeps the running total;
    /// see [`crate::handoff::Consumer::drain_into`]).
    pub fn set_dropped_records(&mut self, dropped: u64) {
        self.counters.dropped_records = dropped;
    }

    /// The counters.
    pub fn counters(&self) -> &CycleCounters {
        &self.counters
    }

    /// One measure's histograms.
    pub fn measure(&self, measure: Measure) -> &MeasureHistogram {
        &self.measures[measure.slot()]
    }

    /// Summary of one measure (ns).
    pub fn summary(&self, measure: Measure) -> HistogramSummary {
        self.measure(measure).summary()
    }

    /// Counters plus every summary, for JSON reports.
    pub fn report(&self) -> CycleReport {
        CycleReport {
            counters: self.counters,
            wake_lateness: self.summary(Measure::WakeLateness),
            compute: self.summary(Measure::Compute),
            state_age: self.summary(Measure::StateAge),
            response: self.summary(Measure::Response),
            end_to_end: self.summary(Measure::EndToEnd),
        }
    }

    /// Clears all samples and counters, keeping the allocations.
    pub fn reset(&mut self) {
        for m in &mut self.measures {
            m.reset();
        }
        self.counters = CycleCounters::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn record_is_one_cache_line() {
        assert_eq!(std::mem::size_of::<CycleRecord>(), 64);
    }

    #[test]
    fn flags_debug_lists_names() {
        let f = CycleFlags::DEADLINE_MISS | CycleFlags::INVALID_INPUT;
        assert_eq!(
            format!("{f:?}"),
            "CycleFlags(DEADLINE_MISS | INVALID_INPUT)"
        );
        assert_eq!(format!("{:?}", CycleFlags::NONE), "CycleFlags(NONE)");
        assert_eq!(CycleFlags::from_bits_truncate(0xff).bits(), 0b111);
    }

    #[test]
    fn deadline_monitor_counts_consecutive() {
        let mut m = DeadlineMonitor::new(1_000);
        let mut r = CycleRecord {
            planned_ns: 10_000,
            ..CycleRecord::EMPTY
        };
        for (end, miss) in [
            (11_000, false),
            (11_001, true),
            (12_000, true),
            (10_500, false),
        ] {
            r.set_cycle_end(end);
            assert_eq!(m.classify(&mut r), miss);
            assert_eq!(r.is_deadline_miss(), miss);
            assert_eq!(m.is_miss(r.planned_ns, end), miss);
        }
        assert_eq!(m.misses(), 2);
        assert_eq!(m.max_consecutive_misses(), 2);
        assert_eq!(m.consecutive_misses(), 0);
    }

    #[test]
    fn optional_measures_only_recorded_when_present() {
        let mut h = CycleHistograms::new().unwrap();
        let mut r = CycleRecord::EMPTY;
        r.wake_lateness_ns = 5_000;
        h.record(&r);
        r.set_state_age_ns(Some(2_000));
        r.mark_stale_input();
        h.record(&r);
        assert_eq!(h.summary(Measure::WakeLateness).count, 2);
        assert_eq!(h.summary(Measure::StateAge).count, 1);
        assert_eq!(h.summary(Measure::EndToEnd).count, 0);
        assert_eq!(h.counters().stale_inputs, 1);
        h.reset();
        assert_eq!(h.counters().cycles, 0);
        assert_eq!(h.summary(Measure::WakeLateness).count, 0);
    }
}
