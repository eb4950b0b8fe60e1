//! Latency histogram plots in the manner of OSADL's latency plots: one bar per 1 µs bucket,
//! counts on a logarithmic axis, so the rare long tail is as visible as the bulk.
//!
//! The input is a daemon's cyclictest-style `.hist` file (`rtdrive_rt::cycle::read_cyclictest`),
//! so a plot can be redrawn from the files alone and compared with a `cyclictest -h` run on the
//! same machine. Values beyond the last bucket are not drawn but counted in the title.

use crate::plot::{load_font, tick, FONT};
use anyhow::{Context, Result};
use plotters::prelude::*;
use std::path::Path;

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 600;

/// Draws `hist` (a `.hist` file) into `png`, titled `title`. Returns a warning if drawn without
/// text (no font).
pub fn draw(hist: &Path, png: &Path, title: &str) -> Result<Option<String>> {
    let file =
        std::fs::File::open(hist).with_context(|| format!("cannot read {}", hist.display()))?;
    let h = rtdrive_rt::cycle::read_cyclictest(std::io::BufReader::new(file))
        .with_context(|| format!("cannot read {}", hist.display()))?;
    let buckets: Vec<(u64, u64)> = h
        .rows
        .iter()
        .filter_map(|(us, counts)| counts.first().map(|c| (*us, *c)))
        .collect();
    let overflows = h.overflows.first().copied().unwrap_or(0);
    let max_us = h.max.first().copied().unwrap_or(0);
    let total: u64 = buckets.iter().map(|b| b.1).sum::<u64>() + overflows;

    let font = load_font();
    let text = font.is_ok();
    let root = BitMapBackend::new(png, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE)?;
    let last_used = buckets
        .iter()
        .filter(|b| b.1 > 0)
        .map(|b| b.0)
        .max()
        .unwrap_or(0);
    let x_end = ((last_used + 1) as f64 * 1.1).max(10.0);
    let y_end = (buckets.iter().map(|b| b.1).max().unwrap_or(1).max(1) as f64) * 2.0;
    let root = if text {
        let mut t = format!("{title}: {total} samples, max {max_us} us");
        if overflows > 0 {
            t.push_str(&format!(
                ", {overflows} beyond {} us (not drawn)",
                buckets.len()
            ));
        }
        root.titled(&t, (FONT, 22))?
    } else {
        root
    };
    let mut chart = ChartBuilder::on(&root)
        .margin(15)
        .x_label_area_size(if text { 45 } else { 0 })
        .y_label_area_size(if text { 80 } else { 0 })
        .build_cartesian_2d(0.0..x_end, (0.5..y_end).log_scale())?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("latency [us]")
            .y_desc("samples (log)")
            .label_style((FONT, 14))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    chart.draw_series(buckets.iter().filter(|b| b.1 > 0).map(|&(us, c)| {
        Rectangle::new(
            [(us as f64, 0.5), (us as f64 + 1.0, c as f64)],
            BLUE.mix(0.8).filled(),
        )
    }))?;
    root.present()
        .with_context(|| format!("cannot write {}", png.display()))?;
    Ok(font.err().map(|why| {
        format!(
            "{why}; the latency plots have no text (install fonts-dejavu-core or set RTDRIVE_FONT)"
        )
    }))
}
