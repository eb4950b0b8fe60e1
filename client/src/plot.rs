//! The PNG plot of a run: the x-y trajectory (with the reference path for tracking) beside one
//! panel per input channel over time, with the configured limits as dashed lines, in the manner
//! of the paper's figures; for an adaptive law, a row below with one panel per estimate over the
//! run, its `[adaptation]` bounds dashed.
//!
//! Rows are decimated while streaming so memory stays bounded however long the run (an hour at
//! 1 kHz is 3.6 million rows): each input and estimate keeps a min/max per time bucket (about one
//! per pixel column, so peaks survive), and each path keeps a point only after it has moved a
//! minimum distance, thinned whenever it grows too long.
//!
//! Text needs a TrueType font, found at run time (`RTDRIVE_FONT`, else a few standard paths such as
//! Debian's `fonts-dejavu-core`) so the build needs no system font libraries; without one the plot
//! is drawn without text.

use crate::report::num;
use anyhow::{Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use rtdrive_control::scenario::{EstimateKey, LawKind, Setup};
use rtdrive_control::sim::{Row, RunSummary};
use rtdrive_record::channels::{self, Channel};
use std::path::Path;

const WIDTH: u32 = 1600;
const HEIGHT: u32 = 900;
/// Height of the row of estimate panels below (adaptive laws only).
const ESTIMATES_HEIGHT: u32 = 380;
/// Time buckets per input panel: about one per pixel column of a panel.
const TIME_BUCKETS: u64 = 800;
/// Most points a path keeps before it is thinned.
const PATH_CAP: usize = 20_000;
/// The registered plot font (shared with the benchmark plots, which register it).
pub(crate) use rtdrive_plot::{load_font, FONT};
/// Most input channels a law has, and most estimates.
const MAX_INPUTS: usize = 4;
const MAX_ESTIMATES: usize = 4;

/// Largest magnitude drawn: keeps axis ranges finite however far a diverged run went.
const PLOT_MAX: f64 = 1e100;

fn plottable(p: (f64, f64)) -> bool {
    p.0.abs() <= PLOT_MAX && p.1.abs() <= PLOT_MAX
}

/// Min and max of a channel over one time bucket, and which came first.
#[derive(Debug, Clone, Copy)]
struct MinMax {
    min: f64,
    max: f64,
    min_first: bool,
}

#[derive(Debug, Clone)]
struct Bucket {
    t: f64,
    values: Vec<Option<MinMax>>,
}

/// A polyline that keeps a point only once it is `min_step` away from the last one kept.
#[derive(Debug, Clone)]
struct PathDecimator {
    points: Vec<(f64, f64)>,
    min_step: f64,
    pending: Option<(f64, f64)>,
}

impl PathDecimator {
    fn new(scale: f64) -> Self {
        PathDecimator {
            points: Vec::new(),
            min_step: (scale / 4000.0).max(1e-12),
            pending: None,
        }
    }

    fn push(&mut self, p: (f64, f64)) {
        if !plottable(p) {
            return;
        }
        let keep = match self.points.last() {
            None => true,
            Some(l) => (p.0 - l.0).hypot(p.1 - l.1) >= self.min_step,
        };
        if keep {
            self.points.push(p);
            self.pending = None;
            if self.points.len() > PATH_CAP {
                let mut i = 0;
                self.points.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.min_step *= 2.0;
            }
        } else {
            self.pending = Some(p);
        }
    }

    fn finish(mut self) -> Vec<(f64, f64)> {
        self.points.extend(self.pending);
        self.points
    }
}

/// Collects what the plot needs from the rows of a run.
pub struct PlotRecorder {
    inputs: &'static [Channel],
    /// The estimates the law has, drawn after the inputs (their buckets' values follow).
    estimates: Vec<EstimateKey>,
    planned_steps: u64,
    k: u64,
    buckets: Vec<Option<Bucket>>,
    robot: PathDecimator,
    reference: Option<PathDecimator>,
}

impl PlotRecorder {
    pub fn new(setup: &Setup) -> Self {
        let s = setup.initial_state;
        // Too fine a first step only costs thinning; too coarse would lose detail.
        let scale = s.x.hypot(s.y).max(1e-9);
        let tracking = setup.law == LawKind::Tracking;
        let initial = setup.controller.estimates();
        PlotRecorder {
            inputs: channels::inputs(setup.law),
            estimates: EstimateKey::ALL
                .into_iter()
                .filter(|k| initial.get(*k).is_some())
                .collect(),
            planned_steps: setup.steps.max(1),
            k: 0,
            buckets: vec![None; TIME_BUCKETS.min(setup.steps.max(1)) as usize],
            robot: PathDecimator::new(scale),
            reference: tracking.then(|| PathDecimator::new(scale)),
        }
    }

    pub fn record(&mut self, row: &Row) {
        let mut values = [0.0; MAX_INPUTS];
        for (v, channel) in values.iter_mut().zip(self.inputs) {
            *v = (channel.value)(row);
        }
        let mut estimates = [0.0; MAX_ESTIMATES];
        for (v, key) in estimates.iter_mut().zip(&self.estimates) {
            *v = row.estimates.get(*key).unwrap_or(f64::NAN);
        }
        let reference = row.step.reference.map(|r| (r.x, r.y));
        self.record_point(
            row.t,
            (row.state.x, row.state.y),
            reference,
            &values[..self.inputs.len()],
            &estimates[..self.estimates.len()],
        );
    }

    /// Records one period from its plotted values: time, position, the reference position (for
    /// tracking), the input channels in [`channels::inputs`] order and the estimates the law has
    /// in `[estimate]` key order.
    pub fn record_point(
        &mut self,
        t: f64,
        position: (f64, f64),
        reference: Option<(f64, f64)>,
        inputs: &[f64],
        estimates: &[f64],
    ) {
        let n = self.buckets.len() as u64;
        let index =
            ((self.k as u128 * n as u128 / self.planned_steps as u128) as u64).min(n - 1) as usize;
        self.k += 1;
        let slots = self.inputs.len() + self.estimates.len();
        let bucket = self.buckets[index].get_or_insert_with(|| Bucket {
            t,
            values: vec![None; slots],
        });
        for (slot, &x) in bucket.values.iter_mut().zip(inputs.iter().chain(estimates)) {
            if !x.is_finite() {
                continue;
            }
            // Beyond this a diverged run's ranges would overflow; the spike still shows.
            let x = x.clamp(-PLOT_MAX, PLOT_MAX);
            match slot {
                None => {
                    *slot = Some(MinMax {
                        min: x,
                        max: x,
                        min_first: true,
                    })
                }
                Some(m) => {
                    if x < m.min {
                        m.min = x;
                        m.min_first = false;
                    } else if x > m.max {
                        m.max = x;
                        m.min_first = true;
                    }
                }
            }
        }
        self.robot.push(position);
        if let (Some(path), Some(r)) = (&mut self.reference, reference) {
            path.push(r);
        }
    }

    /// Records every row of a run's CSV (the columns of `rtdrive_config::record`, as `rtdrive sim
    /// --csv` and the controller daemon write them). Returns the rows read.
    pub fn record_csv(&mut self, path: &Path) -> Result<u64> {
        use std::io::BufRead;
        let file =
            std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = std::io::BufReader::new(file).lines();
        let header = match lines.next() {
            Some(h) => h.with_context(|| format!("cannot read {}", path.display()))?,
            None => anyhow::bail!("{}: empty CSV", path.display()),
        };
        let names: Vec<&str> = header.split(',').collect();
        let column = |name: &str| {
            names
                .iter()
                .position(|n| *n == name)
                .with_context(|| format!("{}: no column `{name}`", path.display()))
        };
        let (t, x, y) = (column("t")?, column("x")?, column("y")?);
        let reference = match (column("xr"), column("yr")) {
            (Ok(a), Ok(b)) => Some((a, b)),
            _ => None,
        };
        let inputs: Vec<usize> = self
            .inputs
            .iter()
            .map(|c| column(c.name))
            .collect::<Result<_>>()?;
        let estimates: Vec<usize> = self
            .estimates
            .iter()
            .map(|k| column(&format!("est_{}", k.name())))
            .collect::<Result<_>>()?;
        let mut rows = 0;
        let mut values = [0.0; MAX_INPUTS];
        let mut estimate_values = [0.0; MAX_ESTIMATES];
        for (i, line) in lines.enumerate() {
            let line = line.with_context(|| format!("cannot read {}", path.display()))?;
            let fields: Vec<&str> = line.split(',').collect();
            let get = |c: usize| -> Result<f64> {
                fields
                    .get(c)
                    .and_then(|f| f.parse::<f64>().ok())
                    .with_context(|| format!("{}: line {}: bad value", path.display(), i + 2))
            };
            for (v, &c) in values.iter_mut().zip(&inputs) {
                *v = get(c)?;
            }
            for (v, &c) in estimate_values.iter_mut().zip(&estimates) {
                *v = get(c)?;
            }
            let r = match reference {
                Some((a, b)) => Some((get(a)?, get(b)?)),
                None => None,
            };
            self.record_point(
                get(t)?,
                (get(x)?, get(y)?),
                r,
                &values[..inputs.len()],
                &estimate_values[..estimates.len()],
            );
            rows += 1;
        }
        Ok(rows)
    }

    /// Draws the PNG. Returns a warning to show the user if the plot had to go without text.
    pub fn render(
        self,
        path: &Path,
        setup: &Setup,
        summary: &RunSummary,
    ) -> Result<Option<String>> {
        let font = load_font();
        let warning = match &font {
            Ok(_) => None,
            Err(why) => Some(format!(
                "{why}; the plot has no text (install fonts-dejavu-core or set RTDRIVE_FONT)"
            )),
        };
        let text = font.is_ok();
        let robot = self.robot.finish();
        let reference = self.reference.map(PathDecimator::finish);
        let buckets: Vec<Bucket> = self.buckets.into_iter().flatten().collect();

        let height = if self.estimates.is_empty() {
            HEIGHT
        } else {
            HEIGHT + ESTIMATES_HEIGHT
        };
        let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = if text {
            let mut title = format!(
                "{}: {} / {} at {} Hz",
                setup.name,
                setup.law.as_str(),
                setup.variant.as_str(),
                setup.rate_hz
            );
            if let Some(t) = summary.diverged_at {
                title.push_str(&format!(" — diverged at t = {t:.2} s"));
            }
            match setup.adaptation {
                Some(a) if a.projection => {
                    title.push_str(", estimates projected onto their bounds")
                }
                Some(_) => title.push_str(", estimate bounds monitored, not projected"),
                None => {}
            }
            root.titled(&title, (FONT, 24))?
        } else {
            root
        };
        let (root, bottom) = if self.estimates.is_empty() {
            (root.clone(), None)
        } else {
            let (top, bottom) = root.split_vertically(root.dim_in_pixel().1 - ESTIMATES_HEIGHT);
            (top, Some(bottom))
        };
        let (left, right) = root.split_horizontally(HEIGHT as i32 - 40);
        draw_trajectory(&left, setup, summary, &robot, reference.as_deref(), text)?;
        let panels = right.split_evenly((self.inputs.len(), 1));
        let t_end = summary.final_time.max(setup.period());
        for (i, (panel, channel)) in panels.iter().zip(self.inputs).enumerate() {
            let series: Vec<(f64, MinMax)> = buckets
                .iter()
                .filter_map(|b| b.values[i].map(|m| (b.t, m)))
                .collect();
            let last = i + 1 == self.inputs.len();
            let limit = (channel.limit)(&setup.configured_limits);
            draw_channel(
                panel,
                channel,
                &series,
                limit,
                (channel.peak)(&summary.peaks),
                t_end,
                last,
                text,
            )?;
        }
        if let Some(bottom) = bottom {
            let panels = bottom.split_evenly((1, self.estimates.len()));
            for (j, (panel, key)) in panels.iter().zip(&self.estimates).enumerate() {
                let i = self.inputs.len() + j;
                let series: Vec<(f64, MinMax)> = buckets
                    .iter()
                    .filter_map(|b| b.values[i].map(|m| (b.t, m)))
                    .collect();
                let bounds = setup.adaptation.and_then(|a| a.estimate_bounds(*key));
                let lo = series
                    .iter()
                    .map(|(_, m)| m.min)
                    .fold(f64::INFINITY, f64::min);
                let hi = series
                    .iter()
                    .map(|(_, m)| m.max)
                    .fold(f64::NEG_INFINITY, f64::max);
                let mut title = format!("{} {}", key.symbol(), key.name());
                if lo <= hi {
                    title.push_str(&format!(": {} to {}", num(lo), num(hi)));
                }
                if let Some((a, b)) = bounds {
                    title.push_str(&format!(" in [{}, {}]", num(a), num(b)));
                }
                let lines: Vec<f64> = bounds.map_or(Vec::new(), |(a, b)| vec![a, b]);
                draw_panel(
                    panel,
                    &title,
                    key.symbol(),
                    &series,
                    &lines,
                    t_end,
                    true,
                    text,
                )?;
            }
        }
        root.present()
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(warning)
    }
}

/// A tick label: at most four significant digits, exponent form outside [1e-3, 1e5).
pub(crate) fn tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || (1e-3..1e5).contains(&a) {
        let decimals = (3.0 - a.log10().floor()).clamp(0.0, 6.0) as usize;
        let s = format!("{v:.decimals$}");
        return if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        };
    }
    let s = format!("{v:.2e}");
    match s.split_once('e') {
        Some((m, e)) if m.contains('.') => {
            format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
        }
        _ => s,
    }
}

/// Pads a range by 5% (or by 1 when it is empty) so lines do not sit on the frame.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = hi - lo;
    let pad = if span > 0.0 {
        0.05 * span
    } else {
        lo.abs().max(1.0) * 0.05
    };
    (lo - pad, hi + pad)
}

fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<((f64, f64), (f64, f64))> {
    points.fold(None, |acc, (x, y)| {
        let ((x0, x1), (y0, y1)) = acc.unwrap_or(((x, x), (y, y)));
        Some(((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))))
    })
}

fn draw_trajectory(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    setup: &Setup,
    summary: &RunSummary,
    robot: &[(f64, f64)],
    reference: Option<&[(f64, f64)]>,
    text: bool,
) -> Result<()> {
    let s0 = setup.initial_state;
    let fs = summary.final_state;
    let tracking = setup.law == LawKind::Tracking;
    // Marks: start, final, and the goal (origin) or the reference's start and end.
    let start = (s0.x, s0.y);
    let end = (fs.x, fs.y);
    let goal = if tracking {
        reference.and_then(|r| r.last().copied())
    } else {
        Some((0.0, 0.0))
    };
    // Scripted goals that came into force within the run.
    let scripted: Vec<(f64, f64)> = setup
        .goals
        .goals()
        .iter()
        .filter(|g| g.t < summary.final_time)
        .map(|g| (g.pose.x, g.pose.y))
        .collect();
    let reference_start = reference.and_then(|r| r.first().copied());
    let everything = robot
        .iter()
        .chain(reference.unwrap_or(&[]))
        .copied()
        .chain([start, end])
        .chain(goal)
        .chain(scripted.iter().copied())
        .filter(|&p| plottable(p));
    let ((x0, x1), (y0, y1)) = bounds(everything).unwrap_or(((-1.0, 1.0), (-1.0, 1.0)));
    let (x0, x1) = padded(x0, x1);
    let (y0, y1) = padded(y0, y1);

    let area = if text {
        area.titled("trajectory", (FONT, 18))?
    } else {
        area.clone()
    };
    let (margin, x_label, y_label) = if text { (15, 40, 70) } else { (15, 0, 0) };
    // Equal aspect: one unit per pixel on both axes of the plotting area.
    let (w, h) = area.dim_in_pixel();
    let pw = (w as f64 - 2.0 * margin as f64 - y_label as f64).max(1.0);
    let ph = (h as f64 - 2.0 * margin as f64 - x_label as f64).max(1.0);
    let upp = ((x1 - x0) / pw).max((y1 - y0) / ph);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let xr = (cx - upp * pw / 2.0)..(cx + upp * pw / 2.0);
    let yr = (cy - upp * ph / 2.0)..(cy + upp * ph / 2.0);

    let mut chart = ChartBuilder::on(&area)
        .margin(margin)
        .x_label_area_size(x_label)
        .y_label_area_size(y_label)
        .build_cartesian_2d(xr, yr)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.x_desc("x")
            .y_desc("y")
            .label_style((FONT, 14))
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v));
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    if !text {
        frame(&chart)?;
    }

    let blue = BLUE.stroke_width(2);
    if let Some(r) = reference {
        let s = chart.draw_series(DashedLineSeries::new(
            r.iter().copied(),
            8,
            6,
            BLACK.mix(0.6).stroke_width(2),
        ))?;
        s.label("reference").legend(|(x, y)| {
            PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6).stroke_width(2))
        });
        if let Some(p) = reference_start {
            chart.draw_series([Circle::new(p, 6, BLACK.mix(0.6).stroke_width(2))])?;
        }
    }
    chart
        .draw_series(LineSeries::new(robot.iter().copied(), blue))?
        .label("robot")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue));
    chart
        .draw_series(plottable(start).then(|| Circle::new(start, 6, GREEN.filled())))?
        .label("start")
        .legend(|(x, y)| Circle::new((x + 10, y), 5, GREEN.filled()));
    if let Some(g) = goal {
        let label = match (tracking, scripted.is_empty()) {
            (true, _) => "reference at end",
            (false, true) => "goal",
            (false, false) => "goals",
        };
        chart
            .draw_series(
                std::iter::once(g)
                    .chain(scripted.iter().copied())
                    .map(|g| Cross::new(g, 8, BLACK.stroke_width(2))),
            )?
            .label(label)
            .legend(|(x, y)| Cross::new((x + 10, y), 5, BLACK.stroke_width(2)));
    }
    if plottable(end) {
        chart
            .draw_series([TriangleMarker::new(end, 8, RED.filled())])?
            .label("final")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, RED.filled()));
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font((FONT, 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn draw_channel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    channel: &Channel,
    series: &[(f64, MinMax)],
    limit: Option<f64>,
    peak: f64,
    t_end: f64,
    last: bool,
    text: bool,
) -> Result<()> {
    let mut title = format!(
        "{}   (max |{}| = {})",
        channel.name,
        channel.label,
        num(peak)
    );
    if let Some(l) = limit {
        title.push_str(&format!(", limit ±{}", num(l)));
    }
    let lines: Vec<f64> = limit.map_or(Vec::new(), |l| vec![l, -l]);
    draw_panel(
        area,
        &title,
        channel.label,
        series,
        &lines,
        t_end,
        last,
        text,
    )
}

/// One value over time: the min/max envelope of `series`, with dashed red lines at each of
/// `lines` (limits or bounds), the time axis labelled when `last`.
#[allow(clippy::too_many_arguments)]
fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    y_label: &str,
    series: &[(f64, MinMax)],
    lines: &[f64],
    t_end: f64,
    last: bool,
    text: bool,
) -> Result<()> {
    let lo = series
        .iter()
        .map(|(_, m)| m.min)
        .fold(f64::INFINITY, f64::min);
    let hi = series
        .iter()
        .map(|(_, m)| m.max)
        .fold(f64::NEG_INFINITY, f64::max);
    let (mut lo, mut hi) = if lo <= hi { (lo, hi) } else { (-1.0, 1.0) };
    for &l in lines {
        lo = lo.min(l);
        hi = hi.max(l);
    }
    let (lo, hi) = padded(lo, hi);

    let area = if text {
        area.titled(title, (FONT, 16))?
    } else {
        area.clone()
    };
    let x_label = if text && last {
        40
    } else if text {
        20
    } else {
        0
    };
    let mut chart = ChartBuilder::on(&area)
        .margin_left(10)
        .margin_right(20)
        .margin_bottom(5)
        .x_label_area_size(x_label)
        .y_label_area_size(if text { 70 } else { 0 })
        .build_cartesian_2d(0.0..t_end, lo..hi)?;
    let mut mesh = chart.configure_mesh();
    if text {
        mesh.y_desc(y_label)
            .label_style((FONT, 13))
            .y_labels(5)
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v));
        if last {
            mesh.x_desc("t [s]");
        }
    } else {
        mesh.x_labels(0).y_labels(0);
    }
    mesh.draw()?;
    if !text {
        frame(&chart)?;
    }

    // The envelope in time order: each bucket's extremes in the order they occurred.
    let envelope = series.iter().flat_map(|(t, m)| {
        if m.min_first {
            [(*t, m.min), (*t, m.max)]
        } else {
            [(*t, m.max), (*t, m.min)]
        }
    });
    chart.draw_series(LineSeries::new(envelope, BLUE.stroke_width(1)))?;
    for &y in lines {
        chart.draw_series(DashedLineSeries::new(
            [(0.0, y), (t_end, y)],
            10,
            6,
            RED.stroke_width(2),
        ))?;
    }
    Ok(())
}

/// Outlines the plotting area: without text the mesh draws no axes.
fn frame(
    chart: &ChartContext<'_, BitMapBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> Result<()> {
    let (x, y) = (chart.x_range(), chart.y_range());
    chart.plotting_area().draw(&Rectangle::new(
        [(x.start, y.start), (x.end, y.end)],
        BLACK.stroke_width(1),
    ))?;
    Ok(())
}
