//! The harness's own arithmetic: percentiles from 1 µs bucket histograms, ratios, formatting.
//!
//! # Overview
//!
//! * [`bucket_quantile_us`] / [`bucket_summary`] — count, min, percentiles, max and mean of a
//!   cyclictest-style histogram (1 µs buckets plus overflows), as a [`HistogramSummary`] in ns,
//!   so `cyclictest -h` output lands in the same table as our HdrHistograms.
//! * [`ratio`] — `product ÷ other`, or nothing when either side is missing or zero.
//! * [`us`] / [`fmt_us`] — ns → µs for the tables.
//!
//! # Why
//!
//! Every number in the report comes from a histogram of *all* samples, never from a mean or a
//! sample of them. Our own measures are HdrHistograms (3 significant digits); cyclictest only
//! gives 1 µs buckets, so its percentiles are computed here with the same rule HdrHistogram
//! uses — the smallest value whose cumulative count reaches `⌈q·N⌉` — and the overflow samples
//! (beyond the bucket range) are placed at cyclictest's exact maximum, the only value known
//! for them, so a tail that left the histogram still shows as a tail.

use rtdrive_rt::cycle::CyclictestHistogram;
use rtdrive_rt::HistogramSummary;

/// The percentiles of the table, as fractions, with their labels and JSON keys.
pub const QUANTILES: [(f64, &str, &str); 5] = [
    (0.5, "p50", "p50"),
    (0.9, "p90", "p90"),
    (0.99, "p99", "p99"),
    (0.999, "p99.9", "p999"),
    (0.9999, "p99.99", "p9999"),
];

/// The rank a quantile needs: `max(1, ⌈q·N⌉)` (HdrHistogram's rule).
pub fn rank(q: f64, n: u64) -> u64 {
    ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).clamp(1, n.max(1))
}

/// The value at quantile `q` of a 1 µs bucket histogram, in µs: the lower edge of the first
/// bucket whose cumulative count reaches [`rank`]; `overflow_value_us` if the rank falls among
/// the `overflows`. `None` when empty.
pub fn bucket_quantile_us(
    counts: &[u64],
    overflows: u64,
    overflow_value_us: u64,
    q: f64,
) -> Option<u64> {
    let n: u64 = counts.iter().sum::<u64>() + overflows;
    if n == 0 {
        return None;
    }
    let r = rank(q, n);
    let mut cum = 0u64;
    for (us, c) in counts.iter().enumerate() {
        cum += c;
        if cum >= r {
            return Some(us as u64);
        }
    }
    Some(overflow_value_us)
}

/// Summary (ns) of thread `thread` of a parsed cyclictest histogram. Min, max and mean are
/// cyclictest's own trailer lines when present (they include overflows); percentiles follow
/// [`bucket_quantile_us`].
pub fn bucket_summary(h: &CyclictestHistogram, thread: usize) -> HistogramSummary {
    let mut counts: Vec<u64> = Vec::new();
    for (bucket, c) in &h.rows {
        let b = *bucket as usize;
        if counts.len() <= b {
            counts.resize(b + 1, 0);
        }
        counts[b] += c.get(thread).copied().unwrap_or(0);
    }
    let overflows = h.overflows.get(thread).copied().unwrap_or(0);
    let n = counts.iter().sum::<u64>() + overflows;
    if n == 0 {
        return HistogramSummary::default();
    }
    let first_nonzero = counts.iter().position(|&c| c > 0).map(|i| i as u64);
    let last_nonzero = counts.iter().rposition(|&c| c > 0).map(|i| i as u64);
    let max_us = h
        .max
        .get(thread)
        .copied()
        .or(last_nonzero)
        .unwrap_or_default();
    let min_us = h
        .min
        .get(thread)
        .copied()
        .or(first_nonzero)
        .unwrap_or(max_us);
    let q = |q| bucket_quantile_us(&counts, overflows, max_us, q).unwrap_or(0) * 1_000;
    let mean = match h.avg.get(thread) {
        Some(a) => *a as f64 * 1_000.0,
        None => {
            let s: u64 = counts.iter().enumerate().map(|(i, c)| i as u64 * c).sum();
            (s + overflows * max_us) as f64 * 1_000.0 / n as f64
        }
    };
    HistogramSummary {
        count: n,
        min: min_us * 1_000,
        p50: q(0.5),
        p90: q(0.9),
        p99: q(0.99),
        p999: q(0.999),
        p9999: q(0.9999),
        max: max_us * 1_000,
        mean,
    }
}

/// Samples of thread `thread` at or above `limit_us` (buckets from `limit_us` on, plus
/// overflows): cyclictest's count of wake-ups later than a period.
pub fn bucket_count_at_or_above(h: &CyclictestHistogram, thread: usize, limit_us: u64) -> u64 {
    let in_buckets: u64 = h
        .rows
        .iter()
        .filter(|(b, _)| *b >= limit_us)
        .filter_map(|(_, c)| c.get(thread))
        .sum();
    in_buckets + h.overflows.get(thread).copied().unwrap_or(0)
}

/// `num ÷ den`, or `None` if either is missing or the denominator is zero.
pub fn ratio(num: Option<u64>, den: Option<u64>) -> Option<f64> {
    match (num, den) {
        (Some(n), Some(d)) if d > 0 => Some(n as f64 / d as f64),
        _ => None,
    }
}

/// ns → µs.
pub fn us(ns: u64) -> f64 {
    ns as f64 / 1_000.0
}

/// ns as µs for a table cell: one decimal below 10 ms, none above.
pub fn fmt_us(ns: u64) -> String {
    let v = us(ns);
    if v >= 10_000.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// A ratio for a table cell (`n/a` when absent).
pub fn fmt_ratio(r: Option<f64>) -> String {
    match r {
        Some(r) => format!("{r:.2}"),
        None => "n/a".into(),
    }
}

/// The value of a summary at one of the [`QUANTILES`] keys (`p50`, `p999`, …), or `min`/`max`.
pub fn at(s: &HistogramSummary, key: &str) -> Option<u64> {
    Some(match key {
        "min" => s.min,
        "p50" => s.p50,
        "p90" => s.p90,
        "p99" => s.p99,
        "p999" => s.p999,
        "p9999" => s.p9999,
        "max" => s.max,
        "count" => s.count,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_follow_hdrhistogram() {
        assert_eq!(rank(0.5, 10), 5);
        assert_eq!(rank(0.99, 10), 10);
        assert_eq!(rank(0.0, 10), 1);
        assert_eq!(rank(1.0, 10), 10);
        assert_eq!(rank(0.5, 0), 1);
    }

    #[test]
    fn quantiles_of_a_known_bucket_histogram() {
        // 100 samples: 50 at 10 µs, 40 at 11 µs, 9 at 20 µs, 1 overflow (max 5000 µs).
        let mut counts = vec![0u64; 100];
        counts[10] = 50;
        counts[11] = 40;
        counts[20] = 9;
        let q = |p| bucket_quantile_us(&counts, 1, 5_000, p).unwrap();
        assert_eq!(q(0.5), 10);
        assert_eq!(q(0.51), 11);
        assert_eq!(q(0.9), 11);
        assert_eq!(q(0.91), 20);
        assert_eq!(q(0.99), 20);
        assert_eq!(q(0.999), 5_000);
        assert_eq!(bucket_quantile_us(&[0, 0], 0, 0, 0.5), None);
    }
}
