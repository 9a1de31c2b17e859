//! Plots and the report page of a run folder: per case, the desired, measured and true angle
//! averaged over its completed trials with their spread, the control input and the error,
//! laid out as the paper's figures (angle | input | error, one row per driven joint); and
//! report.md, which links the tables and shows the plots grouped as the paper's figures are.
//!
//! Plots are drawn from the MCAP logs, read back case by case and in trial order, so they
//! are the same whatever order the trials ran in, and the memory they need is one case's
//! averages, not the run's logs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use rayon::prelude::*;

use crate::analysis::report::Summary;
use crate::experiment::config::Logging;
use crate::records::logs::LogError;
use crate::trial::identity::CaseInfo;
use crate::trial::metrics::Trace;

/// Points per curve at most: enough for a smooth curve in a figure, few enough to keep an
/// SVG small.
const POINTS: usize = 400;

/// A run with more cases than this is a sweep: a plot per point would be thousands of files
/// nobody opens. Its report page says so; the tables hold every case.
pub(crate) const MAX_PLOTTED_CASES: usize = 200;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error(transparent)]
    Log(#[from] LogError),
    #[error("drawing {path}: {message}")]
    Draw { path: String, message: String },
    #[error(transparent)]
    Storage(#[from] crate::storage::WriteError),
}

/// Running sums of one quantity at each plotted instant, over trials, in fixed point: integer
/// sums do not depend on the order they are added in, so trials finishing in any order on
/// any number of threads give the same plot, byte for byte. The quantum (2⁻²⁰ of the unit,
/// about 10⁻⁶) is far below what a plot can show, and leaves room for 10⁵ trials of squared
/// errors of 10³ mrad before a sum saturates.
#[derive(Clone, Debug, Default)]
struct Band {
    sum: Vec<i64>,
    sq: Vec<i64>,
    n: Vec<u32>,
}

const SCALE: f64 = 1_048_576.0;

impl Band {
    fn sized(points: usize) -> Band {
        Band { sum: vec![0; points], sq: vec![0; points], n: vec![0; points] }
    }
    fn add(&mut self, values: impl Iterator<Item = f64>) {
        for (k, v) in values.take(self.sum.len()).enumerate() {
            if v.is_finite() {
                self.sum[k] = self.sum[k].saturating_add((v * SCALE).round() as i64);
                self.sq[k] = self.sq[k].saturating_add((v * v * SCALE).round() as i64);
                self.n[k] += 1;
            }
        }
    }
    /// Mean and sample SD at each instant that some trial reached.
    fn mean_sd(&self) -> Vec<(f64, f64)> {
        (0..self.sum.len())
            .take_while(|&k| self.n[k] > 0)
            .map(|k| {
                let n = f64::from(self.n[k]);
                let (s, q) = (self.sum[k] as f64 / SCALE, self.sq[k] as f64 / SCALE);
                let mean = s / n;
                let var = if n > 1.0 { ((q - s * s / n) / (n - 1.0)).max(0.0) } else { 0.0 };
                (mean, var.sqrt())
            })
            .collect()
    }
}

/// One joint's averages over a case's completed trials.
#[derive(Clone, Debug, Default)]
struct JointBands {
    desired: Band,
    measured: Band,
    truth: Band,
    input: Band,
    error: Band,
}

/// A case's averages over its completed trials, on the nominal grid t = k·stride·period.
/// The sums are allocated at the first trial: a case none of whose trials completed costs
/// nothing.
#[derive(Debug)]
pub struct CaseBands {
    period_s: f64,
    stride: usize,
    points: usize,
    driven: usize,
    trials: u32,
    joints: Vec<JointBands>,
}

impl CaseBands {
    /// For a case of `steps` cycles of `period_s` over `joints` driven joints.
    pub fn new(steps: u64, period_s: f64, joints: usize) -> CaseBands {
        let steps = usize::try_from(steps).unwrap_or(usize::MAX).max(1);
        let stride = steps.div_ceil(POINTS).max(1);
        let points = steps.div_ceil(stride);
        CaseBands { period_s, stride, points, driven: joints, trials: 0, joints: Vec::new() }
    }

    /// Add one completed trial's cycles.
    pub fn add(&mut self, trace: &Trace) {
        if self.joints.is_empty() {
            let n = self.points;
            let band = JointBands {
                desired: Band::sized(n),
                measured: Band::sized(n),
                truth: Band::sized(n),
                input: Band::sized(n),
                error: Band::sized(n),
            };
            self.joints = vec![band; self.driven];
        }
        let joints = trace.joints.max(1);
        for (j, bands) in self.joints.iter_mut().enumerate() {
            let cycles = || trace.cycles.iter().skip(j).step_by(joints).step_by(self.stride);
            bands.desired.add(cycles().map(|c| c.reference.angle));
            bands.measured.add(cycles().map(|c| c.measured));
            bands.truth.add(cycles().filter_map(|c| c.true_angle));
            bands.input.add(cycles().map(|c| c.output.u));
            bands.error.add(cycles().map(|c| (c.measured - c.reference.angle) * 1e3));
        }
        self.trials += 1;
    }

    fn time_s(&self, k: usize) -> f64 {
        (k * self.stride) as f64 * self.period_s
    }
}

/// The bands of every case of a run, filled as its trials complete.
pub struct Collector {
    /// Per case of the run, in order, its bands if it is plotted.
    cases: Vec<(std::sync::Arc<str>, Option<std::sync::Mutex<CaseBands>>)>,
}

impl Collector {
    /// Bands for every case whose trials keep full logs, or for none when there are too many
    /// cases to plot. A case that logs less is not plotted: after a resume, the bands of its
    /// earlier trials could not be read back from their logs, and the plot would depend on
    /// whether the run was stopped.
    pub fn new(cases: &[CaseInfo]) -> Collector {
        let plotted = |c: &CaseInfo| cases.len() <= MAX_PLOTTED_CASES && c.log == Logging::Full;
        let cases = cases
            .iter()
            .filter(|_| cases.len() <= MAX_PLOTTED_CASES)
            .map(|c| {
                let bands =
                    plotted(c).then(|| std::sync::Mutex::new(CaseBands::new(c.steps, c.period_s, c.joints.len())));
                (c.name.clone(), bands)
            })
            .collect();
        Collector { cases }
    }

    /// [`new`](Collector::new) for a plan's cases, whose records are made only if it has few
    /// enough to plot.
    pub fn of_plan(plan: &crate::experiment::config::Plan) -> Collector {
        if plan.cases.len() > MAX_PLOTTED_CASES {
            return Collector { cases: Vec::new() };
        }
        Collector::new(&CaseInfo::of(plan))
    }

    /// Whether `case` is plotted, so that its trials' cycles are worth keeping.
    pub fn plots(&self, case: &str) -> bool {
        self.cases.iter().any(|(name, bands)| &**name == case && bands.is_some())
    }

    pub fn add(&self, case: &str, trace: &Trace) {
        if let Some((_, Some(bands))) = self.cases.iter().find(|(name, _)| &**name == case) {
            bands.lock().unwrap_or_else(std::sync::PoisonError::into_inner).add(trace);
        }
    }

    /// Each case's bands, `None` where it is not plotted; empty when no case is.
    pub fn into_bands(self) -> Vec<Option<CaseBands>> {
        self.cases
            .into_iter()
            .map(|(_, b)| b.map(|b| b.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner)))
            .collect()
    }
}

/// The joint's name as the paper writes it.
fn joint_label(key: &str) -> &str {
    match key {
        "abad" => "θ1 (AB/AD)",
        "fe" => "θ2 (F/E)",
        other => other,
    }
}

/// Draw `plots/<case>.svg` from the case's completed trials. Returns `None` when it has none.
fn draw_case(run_dir: &Path, case: &CaseInfo, bands: &CaseBands) -> Result<Option<PathBuf>, PlotError> {
    if bands.trials == 0 {
        return Ok(None);
    }
    let path = run_dir.join("plots").join(format!("{}.svg", case.name));
    let shown = path.display().to_string();
    let err = move |message: String| PlotError::Draw { path: shown.clone(), message };
    let mut svg = String::new();
    {
        let rows = bands.joints.len().max(1);
        let root = SVGBackend::with_string(&mut svg, (1200, 300 * rows as u32)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let title = format!("{}: mean of {} completed trial(s), band ± 1 SD", case.name, bands.trials);
        let root = root.titled(&title, ("sans-serif", 18)).map_err(|e| err(e.to_string()))?;
        let panels = root.split_evenly((rows, 3));
        let n = f64::from(bands.trials);
        for (j, jb) in bands.joints.iter().enumerate() {
            let key = case.joints.get(j).map_or("?", String::as_str);
            let desired: Vec<(f64, f64)> = jb.desired.mean_sd();
            let measured = jb.measured.mean_sd();
            let truth = jb.truth.mean_sd();
            let input = jb.input.mean_sd();
            let error = jb.error.mean_sd();
            let t_end = bands.time_s(desired.len().saturating_sub(1)).max(1e-9);
            let angle_curves: Vec<(&str, &[(f64, f64)], RGBColor)> = [
                Some(("desired θd", &desired[..], BLACK)),
                Some(("measured θ (IMU)", &measured[..], RGBColor(31, 119, 180))),
                (!truth.is_empty()).then_some(("true θ", &truth[..], RGBColor(214, 39, 40))),
            ]
            .into_iter()
            .flatten()
            .collect();
            let panel = |area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
                         caption: String,
                         y_desc: &str,
                         curves: &[(&str, &[(f64, f64)], RGBColor)],
                         y_fixed: Option<(f64, f64)>|
             -> Result<(), PlotError> {
                let (lo, hi) = y_fixed.unwrap_or_else(|| {
                    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
                    for (_, c, _) in curves {
                        for (m, s) in c.iter().filter(|(m, s)| m.is_finite() && s.is_finite()) {
                            lo = lo.min(m - s);
                            hi = hi.max(m + s);
                        }
                    }
                    if !(lo.is_finite() && hi.is_finite()) {
                        (0.0, 1.0)
                    } else {
                        let pad = ((hi - lo) * 0.08).max(1e-6);
                        (lo - pad, hi + pad)
                    }
                });
                let mut chart = ChartBuilder::on(area)
                    .caption(caption, ("sans-serif", 14))
                    .margin(8)
                    .x_label_area_size(30)
                    .y_label_area_size(56)
                    .build_cartesian_2d(0.0..t_end, lo..hi)
                    .map_err(|e| err(e.to_string()))?;
                chart
                    .configure_mesh()
                    .x_desc("t [s]")
                    .y_desc(y_desc)
                    .max_light_lines(0)
                    .draw()
                    .map_err(|e| err(e.to_string()))?;
                for (label, curve, color) in curves {
                    let points = || curve.iter().enumerate().map(|(k, p)| (bands.time_s(k), *p));
                    if n > 1.0 {
                        let upper = points().map(|(t, (m, s))| (t, m + s));
                        let lower: Vec<(f64, f64)> = points().map(|(t, (m, s))| (t, m - s)).collect();
                        let outline: Vec<(f64, f64)> = upper.chain(lower.into_iter().rev()).collect();
                        chart
                            .draw_series(std::iter::once(Polygon::new(outline, color.mix(0.2).filled())))
                            .map_err(|e| err(e.to_string()))?;
                    }
                    let c = *color;
                    chart
                        .draw_series(LineSeries::new(points().map(|(t, (m, _))| (t, m)), c.stroke_width(2)))
                        .map_err(|e| err(e.to_string()))?
                        .label(*label)
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|e| err(e.to_string()))?;
                Ok(())
            };
            let label = joint_label(key);
            let blue = RGBColor(31, 119, 180);
            panel(&panels[3 * j], format!("angle {label}"), "rad", &angle_curves, None)?;
            panel(
                &panels[3 * j + 1],
                format!("control input u, {key}"),
                "PWM %",
                &[("u", &input[..], blue)],
                Some((-5.0, 105.0)),
            )?;
            panel(&panels[3 * j + 2], format!("error e = θ − θd, {key}"), "mrad", &[("e", &error[..], blue)], None)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let dir = run_dir.join("plots");
    std::fs::create_dir_all(&dir).map_err(|e| crate::storage::WriteError::new(&dir, e))?;
    crate::storage::write_atomic(&path, &svg)?;
    Ok(Some(path))
}

/// Draw every case's plot from its bands (`bands[i]` is `cases[i]`'s), cases in parallel, and
/// write report.md. Returns the files written.
pub(crate) fn draw(
    run_dir: &Path,
    cases: &[CaseInfo],
    bands: &[Option<CaseBands>],
    summary: &Summary,
) -> Result<Vec<PathBuf>, PlotError> {
    let plotted: Vec<Option<PathBuf>> = if cases.len() <= MAX_PLOTTED_CASES && bands.len() == cases.len() {
        cases
            .par_iter()
            .zip(bands)
            .map(|(c, b)| b.as_ref().map_or(Ok(None), |b| draw_case(run_dir, c, b)))
            .collect::<Result<_, _>>()?
    } else {
        vec![None; cases.len()]
    };
    let page = run_dir.join("report.md");
    crate::storage::write_atomic(&page, &report_page(cases, summary, &plotted))?;
    Ok(plotted.into_iter().flatten().chain(std::iter::once(page)).collect())
}

/// Which of the paper's figures a case belongs to, by its name.
fn figure(name: &str) -> &'static str {
    let q = name.strip_prefix('q').and_then(|n| n.parse::<u32>().ok());
    match q {
        Some(1..=4) => "Single actuator, q1..q4 (the paper's Fig. gf1)",
        Some(5..=8) => "Both actuators, q5..q8 (the paper's Fig. gf2)",
        _ if name.starts_with("harmonic") => "Harmonic trajectories a..f (the paper's Fig. siteach, top)",
        _ if name.starts_with("teach") => "Teach and repeat g..n (the paper's Fig. siteach, bottom)",
        _ => "Other cases",
    }
}

fn report_page(cases: &[CaseInfo], summary: &Summary, plotted: &[Option<PathBuf>]) -> String {
    let mut out = format!("# {}: report\n\n", summary.experiment);
    out += "Tables: [summary.md](summary.md) (the paper's layout, with its values and our ratio), \
            [summary.csv](summary.csv) (one row per trial and joint), [summary.json](summary.json), \
            [summary.parquet](summary.parquet) (summary.csv's rows of every case, typed); \
            per-trial logs in [trials/](trials/) (MCAP; Foxglove opens them); provenance in \
            [run.json](run.json).\n\n";
    out += "Each plot is one case: per driven joint (rows) the angle, the control input and the \
            error, averaged over the case's completed trials, with a band of ± 1 SD over trials. \
            Time is in seconds (the paper's figures use centiseconds).\n\n";
    if cases.len() > MAX_PLOTTED_CASES {
        // A heading per case would make a page of 10⁵ headings that no one reads: the tables
        // hold every case, and summary.md's Sweep section shows them over the grid.
        let completed: u64 = summary.by_case.iter().map(|c| u64::from(c.completed)).sum();
        let trials: u64 = summary.by_case.iter().map(|c| u64::from(c.trials)).sum();
        let _ = writeln!(
            out,
            "This run has {} cases, more than {MAX_PLOTTED_CASES}: it is a sweep, so no plot was drawn and no \
             case is listed here; {completed} of its {trials} trials completed. The tables hold every case, and \
             [summary.md](summary.md)'s Sweep section shows them over the grid.",
            cases.len()
        );
        return out;
    }
    let mut current = "";
    for ((case, plot), count) in cases.iter().zip(plotted).zip(&summary.by_case) {
        let fig = figure(&case.name);
        if fig != current {
            let _ = writeln!(out, "## {fig}\n");
            current = fig;
        }
        let (done, total) = (count.completed, count.trials);
        let _ = writeln!(out, "### {}\n\n{} ({done}/{total} trials completed)\n", case.name, case.description);
        match plot {
            Some(p) => {
                let file = p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
                let _ = writeln!(out, "![{}](plots/{file})\n", case.name);
            }
            None if case.log != Logging::Full => {
                out += "Not plotted: its trials do not keep full logs (`trial.log`).\n\n";
            }
            None => out += "No completed trial, so no plot.\n\n",
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_band_is_the_same_whatever_order_its_trials_come_in() {
        // Values with long fractions, whose float sums would depend on the order.
        let trials: Vec<Vec<f64>> =
            (0..40).map(|t| (0..10).map(|k| ((t * 7 + k * 13) as f64 * 0.123_456_789).sin() * 3.3).collect()).collect();
        let band = |order: &mut dyn Iterator<Item = &Vec<f64>>| {
            let mut b = Band::sized(10);
            order.for_each(|v| b.add(v.iter().copied()));
            b.mean_sd()
        };
        let forward = band(&mut trials.iter());
        let backward = band(&mut trials.iter().rev());
        let bits = |v: &[(f64, f64)]| v.iter().map(|(m, s)| (m.to_bits(), s.to_bits())).collect::<Vec<_>>();
        assert_eq!(bits(&forward), bits(&backward));
        // And it is the mean and sample SD, to the quantum.
        let at0: Vec<f64> = trials.iter().map(|v| v[0]).collect();
        let exact = crate::trial::metrics::Spread::of(&at0);
        assert!((forward[0].0 - exact.mean).abs() < 1e-5 && (forward[0].1 - exact.sd).abs() < 1e-5, "{forward:?}");
    }

    #[test]
    fn a_band_ends_where_no_trial_reached_and_skips_non_finite_values() {
        let mut b = Band::sized(5);
        b.add([1.0, f64::NAN, 3.0].into_iter());
        b.add([3.0, 2.0].into_iter());
        let ms = b.mean_sd();
        assert_eq!(ms.len(), 3, "{ms:?}");
        assert_eq!(ms[0], (2.0, 2f64.sqrt()));
        assert_eq!(ms[1], (2.0, 0.0));
        assert_eq!(ms[2], (3.0, 0.0));
    }

    #[test]
    fn a_long_case_is_plotted_on_at_most_the_points_grid() {
        let bands = CaseBands::new(1_000_000, 0.01, 2);
        assert!(bands.points <= POINTS && bands.points * bands.stride >= 1_000_000);
        let short = CaseBands::new(10, 0.01, 1);
        assert_eq!((short.points, short.stride), (10, 1));
        assert_eq!(short.time_s(3), 0.03);
    }

    #[test]
    fn the_figures_follow_the_case_names() {
        assert_eq!(figure("q1"), figure("q4"));
        assert_eq!(figure("q5"), figure("q8"));
        assert_ne!(figure("q4"), figure("q5"));
        assert_eq!(figure("q9"), "Other cases");
        assert_eq!(figure("harmonic-b"), figure("harmonic-f"));
    }
}
