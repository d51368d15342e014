//! PNG plots in the layout of the paper's Figs 7-10: stacked panels of L1/L,
//! th1, th2 (and the tension T when the curves carry it) against time in
//! orbits.
//!
//! Conventions, the same in every figure:
//! - the legend sits in a strip above the panels, never on the data;
//! - colours are the Okabe–Ito palette (safe for colour-blind readers), and
//!   each curve also has its own line style (solid, dashed, dotted, dash-dot);
//! - a curve with gaps (NaN samples: frames the camera did not see) is drawn
//!   with gaps, never joined across them;
//! - tick labels are 15 px, axis titles 16 px at the default size.

use std::path::Path;

use plotters::prelude::*;

use crate::simulate::Trajectory;

/// How a curve is stroked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dash {
    /// Solid line.
    #[default]
    Solid,
    /// Long dashes.
    Dashed,
    /// Dots.
    Dotted,
    /// Dash and dot.
    DashDot,
}

/// One curve set to draw (e.g. a simulated transit, or a planned profile
/// overlaid on the constant-speed one). NaN samples are gaps.
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Time [orbits].
    pub t_orbits: Vec<f64>,
    /// L1 / L [-] (NaN: not drawn in that panel).
    pub l1_over_l: Vec<f64>,
    /// th1 [deg].
    pub theta1_deg: Vec<f64>,
    /// th2 [deg].
    pub theta2_deg: Vec<f64>,
    /// Tension T [N] during the transit, if known (a fourth panel).
    pub tension_n: Vec<f64>,
    /// Line style; `None`: by the curve's place (solid, dashed, dotted, dash-dot).
    pub dash: Option<Dash>,
}

/// A plot that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw plot {path}: {message}")]
pub struct PlotError {
    /// The PNG file.
    pub path: String,
    /// The backend's message.
    pub message: String,
}

/// The Okabe–Ito colours, in the order curves take them (yellow, hard to
/// see on white, last).
pub const OKABE_ITO: [RGBColor; 7] = [
    RGBColor(0, 114, 178),   // blue
    RGBColor(213, 94, 0),    // vermillion
    RGBColor(0, 158, 115),   // bluish green
    RGBColor(204, 121, 167), // reddish purple
    RGBColor(230, 159, 0),   // orange
    RGBColor(86, 180, 233),  // sky blue
    RGBColor(0, 0, 0),       // black
];

/// Tick label and axis title sizes [px].
const TICK_PX: u32 = 15;
const AXIS_PX: u32 = 16;

impl Series {
    /// The curves of a simulated trajectory, with its tension over the transit.
    pub fn from_trajectory(label: &str, traj: &Trajectory, l_m: f64, orbit_period_s: f64) -> Self {
        let s = &traj.samples;
        Self {
            label: label.to_owned(),
            t_orbits: s.iter().map(|x| x.t_s / orbit_period_s).collect(),
            l1_over_l: s.iter().map(|x| x.profile.l1_m / l_m).collect(),
            theta1_deg: s.iter().map(|x| x.angles[0].to_degrees()).collect(),
            theta2_deg: s.iter().map(|x| x.angles[1].to_degrees()).collect(),
            tension_n: s
                .iter()
                .enumerate()
                .map(|(k, x)| if k <= traj.tf_index { x.t_n } else { f64::NAN })
                .collect(),
            dash: None,
        }
    }

    /// A profile's L1 / L alone (no angles), at 401 instants of its transit.
    pub fn l1_of(
        label: &str,
        profile: &dyn crate::profile::Profile,
        l_m: f64,
        orbit_period_s: f64,
        dash: Dash,
    ) -> Self {
        let tf = profile.duration_s();
        let t: Vec<f64> = (0..=400).map(|k| tf * f64::from(k) / 400.0).collect();
        Self {
            label: label.to_owned(),
            t_orbits: t.iter().map(|t| t / orbit_period_s).collect(),
            l1_over_l: t.iter().map(|&t| profile.at(t).l1_m / l_m).collect(),
            theta1_deg: vec![f64::NAN; t.len()],
            theta2_deg: vec![f64::NAN; t.len()],
            tension_n: Vec::new(),
            dash: Some(dash),
        }
    }

    /// The same with its line style fixed.
    pub fn with_dash(mut self, dash: Dash) -> Self {
        self.dash = Some(dash);
        self
    }
}

/// Draws the panels for all `series` (in order: the first lies beneath) into
/// a 900x1000 PNG at `path`; a T panel is added when a series has a tension.
pub fn plot_panels(path: &Path, title: &str, series: &[Series]) -> Result<(), PlotError> {
    draw(path, title, series).map_err(|e| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;
type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn draw(path: &Path, title: &str, series: &[Series]) -> DrawResult {
    let root = BitMapBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let styles: Vec<(RGBColor, Dash)> = (0..series.len()).map(|k| style(k, series[k].dash)).collect();
    let (legend, body) = root.split_vertically(legend_height(series.len()));
    draw_legend(
        &legend,
        series.iter().map(|s| s.label.as_str()).zip(styles.iter().copied()),
    )?;
    let t_max = series
        .iter()
        .flat_map(|s| s.t_orbits.iter().copied())
        .fold(0.0_f64, f64::max)
        .max(1e-9);
    type Pick = fn(&Series) -> &Vec<f64>;
    let mut rows: Vec<(&str, Pick)> = vec![
        ("L1 / L", |s| &s.l1_over_l),
        ("theta1 [deg]", |s| &s.theta1_deg),
        ("theta2 [deg]", |s| &s.theta2_deg),
    ];
    if series.iter().any(|s| s.tension_n.iter().any(|t| t.is_finite())) {
        rows.push(("T [N]", |s| &s.tension_n));
    }
    let panels = body.split_evenly((rows.len(), 1));
    for (panel, (ylabel, pick)) in panels.iter().zip(rows) {
        let (lo, hi) = series
            .iter()
            .flat_map(|s| pick(s).iter().copied())
            .filter(|y| y.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(1e-6);
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(42)
            .y_label_area_size(78)
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc("t [orbits]")
            .y_desc(ylabel)
            .label_style(("sans-serif", TICK_PX))
            .axis_desc_style(("sans-serif", AXIS_PX))
            .draw()?;
        for (s, &(colour, dash)) in series.iter().zip(&styles) {
            for run in runs(&s.t_orbits, pick(s)) {
                stroke(&mut chart, run, colour, dash)?;
            }
        }
    }
    root.present()?;
    Ok(())
}

/// Raw and filtered angles against time; gaps stay gaps.
#[derive(Debug, Clone, Default)]
pub struct AngleSeries {
    /// Time [s].
    pub t_s: Vec<f64>,
    /// th1 raw, th1 filtered, th2 raw, th2 filtered [rad].
    pub curves: [Vec<Option<f64>>; 4],
    /// The orbit period [s], when known: the time axis is then in orbits, as
    /// in every other figure; otherwise in seconds.
    pub orbit_period_s: Option<f64>,
}

/// Two panels (th1, th2), raw and filtered, into a 900x700 PNG.
pub fn plot_angles(path: &Path, title: &str, s: &AngleSeries) -> Result<(), PlotError> {
    draw_angles(path, title, s).map_err(|e| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

fn draw_angles(path: &Path, title: &str, s: &AngleSeries) -> DrawResult {
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let (scale, unit) = match s.orbit_period_s {
        Some(p) if p > 0.0 => (1.0 / p, "t [orbits]"),
        _ => (1.0, "t [s]"),
    };
    let t: Vec<f64> = s.t_s.iter().map(|t| t * scale).collect();
    let raw = (RGBColor(150, 150, 150), Dash::Dotted);
    let filtered = (OKABE_ITO[1], Dash::Solid);
    let (legend, body) = root.split_vertically(legend_height(2));
    draw_legend(&legend, [("raw", raw), ("zero-phase filtered", filtered)].into_iter())?;
    let panels = body.split_evenly((2, 1));
    let (t0, t1) = (t.first().copied().unwrap_or(0.0), t.last().copied().unwrap_or(1.0));
    let t1 = if t1 > t0 { t1 } else { t0 + 1e-9 };
    for (p, (name, (r, f))) in panels.iter().zip([
        ("theta1 [deg]", (&s.curves[0], &s.curves[1])),
        ("theta2 [deg]", (&s.curves[2], &s.curves[3])),
    ]) {
        let deg =
            |c: &Vec<Option<f64>>| -> Vec<f64> { c.iter().map(|v| v.map_or(f64::NAN, f64::to_degrees)).collect() };
        let (r, f) = (deg(r), deg(f));
        let (lo, hi) = r
            .iter()
            .chain(&f)
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(p)
            .margin(10)
            .x_label_area_size(42)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .x_desc(unit)
            .y_desc(name)
            .label_style(("sans-serif", TICK_PX))
            .axis_desc_style(("sans-serif", AXIS_PX))
            .draw()?;
        for (curve, (colour, dash)) in [(&r, raw), (&f, filtered)] {
            for run in runs(&t, curve) {
                stroke(&mut chart, run, colour, dash)?;
            }
        }
    }
    root.present()?;
    Ok(())
}

/// The colour and dash of the `k`-th curve.
fn style(k: usize, dash: Option<Dash>) -> (RGBColor, Dash) {
    const DASHES: [Dash; 4] = [Dash::Solid, Dash::Dashed, Dash::Dotted, Dash::DashDot];
    (OKABE_ITO[k % OKABE_ITO.len()], dash.unwrap_or(DASHES[k % DASHES.len()]))
}

/// Rows of the legend strip: three entries per row.
fn legend_height(entries: usize) -> u32 {
    10 + 26 * entries.div_ceil(3).max(1) as u32
}

/// The legend, in a strip of its own: a line sample and the label per entry.
fn draw_legend<'a>(area: &Area, entries: impl Iterator<Item = (&'a str, (RGBColor, Dash))>) -> DrawResult {
    let width = area.dim_in_pixel().0 as i32;
    let column = (width - 100) / 3;
    for (k, (label, (colour, dash))) in entries.enumerate() {
        let (x, y) = (80 + column * (k as i32 % 3), 18 + 26 * (k as i32 / 3));
        for (a, b) in dash_segments(dash, 36.0) {
            area.draw(&PathElement::new(
                [(x + a as i32, y), (x + b as i32, y)],
                colour.stroke_width(3),
            ))?;
        }
        area.draw(&Text::new(
            label.to_owned(),
            (x + 44, y - 9),
            ("sans-serif", TICK_PX + 1),
        ))?;
    }
    Ok(())
}

/// The drawn stretches `[from, to]` of a dash pattern along `length` px.
fn dash_segments(dash: Dash, length: f64) -> Vec<(f64, f64)> {
    let pattern: &[(f64, f64)] = match dash {
        Dash::Solid => return vec![(0.0, length)],
        Dash::Dashed => &[(10.0, 6.0)],
        Dash::Dotted => &[(3.0, 4.0)],
        Dash::DashDot => &[(10.0, 4.0), (3.0, 4.0)],
    };
    let mut out = Vec::new();
    let mut at = 0.0;
    'outer: loop {
        for &(on, off) in pattern {
            if at >= length {
                break 'outer;
            }
            out.push((at, (at + on).min(length)));
            at += on + off;
        }
    }
    out
}

/// Strokes one gap-free run in `dash`, the dashes laid out along the curve
/// in pixels so they look the same at any scale.
fn stroke<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    run: Vec<(f64, f64)>,
    colour: RGBColor,
    dash: Dash,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = colour.stroke_width(2);
    if dash == Dash::Solid || run.len() < 2 {
        chart.draw_series(LineSeries::new(run, style))?;
        return Ok(());
    }
    // Walk the curve in pixel space and keep the "on" stretches of the pattern.
    let px: Vec<(i32, i32)> = run.iter().map(|&p| chart.backend_coord(&p)).collect();
    let mut along = vec![0.0];
    for w in px.windows(2) {
        let d = f64::from(w[1].0 - w[0].0).hypot(f64::from(w[1].1 - w[0].1));
        along.push(along.last().copied().unwrap_or(0.0) + d);
    }
    let total = along.last().copied().unwrap_or(0.0);
    for (a, b) in dash_segments(dash, total) {
        let piece: Vec<(f64, f64)> = run
            .iter()
            .zip(&along)
            .filter(|(_, &s)| s >= a && s <= b)
            .map(|(p, _)| *p)
            .collect();
        if piece.len() >= 2 {
            chart.draw_series(LineSeries::new(piece, style))?;
        } else if let Some(&p) = piece.first() {
            chart.draw_series(std::iter::once(Circle::new(p, 1, style.filled())))?;
        }
    }
    Ok(())
}

/// The stretches of `(t, y)` between non-finite samples.
fn runs(t: &[f64], y: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for (&ti, &yi) in t.iter().zip(y) {
        if yi.is_finite() && ti.is_finite() {
            if let Some(r) = out.last_mut() {
                r.push((ti, yi));
            }
        } else if out.last().is_some_and(|r| !r.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.into_iter().filter(|r| !r.is_empty()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_split_curves_and_dashes_cover_their_length() {
        let t = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [1.0, 2.0, f64::NAN, 4.0, 5.0, 6.0];
        let r = runs(&t, &y);
        assert_eq!(
            r,
            vec![vec![(0.0, 1.0), (1.0, 2.0)], vec![(3.0, 4.0), (4.0, 5.0), (5.0, 6.0)]]
        );
        assert_eq!(dash_segments(Dash::Solid, 30.0), vec![(0.0, 30.0)]);
        let d = dash_segments(Dash::Dashed, 40.0);
        assert_eq!(d.first(), Some(&(0.0, 10.0)));
        assert!(d.iter().all(|&(a, b)| b - a <= 10.0 && b <= 40.0));
        // Each curve differs from the next in colour and in line style.
        for k in 0..6 {
            let (a, b) = (style(k, None), style(k + 1, None));
            assert!(a.0 != b.0 && a.1 != b.1, "curves {k} and {}", k + 1);
        }
    }

    #[test]
    fn the_legend_sits_in_its_own_strip_above_the_panels() {
        use opencv::core::Vec3b;
        use opencv::prelude::*;
        let dir = tempfile::tempdir().expect("tmp");
        let png = dir.path().join("p.png");
        let curve = |label: &str, f: f64| Series {
            label: label.into(),
            t_orbits: (0..100).map(|k| f64::from(k) / 50.0).collect(),
            l1_over_l: (0..100).map(|k| 0.1 + 0.008 * f64::from(k)).collect(),
            theta1_deg: (0..100).map(|k| (f * f64::from(k)).sin()).collect(),
            theta2_deg: (0..100).map(|k| (f * f64::from(k)).cos()).collect(),
            ..Series::default()
        };
        plot_panels(&png, "layout", &[curve("a", 0.1), curve("b", 0.2)]).expect("draws");
        let img = opencv::imgcodecs::imread(png.to_str().expect("utf8"), opencv::imgcodecs::IMREAD_COLOR).expect("png");
        let strip = 30 + legend_height(2) as i32;
        let has = |c: RGBColor, rows: std::ops::Range<i32>| {
            rows.into_iter().any(|y| {
                (0..img.cols()).any(|x| {
                    let p = img.at_2d::<Vec3b>(y, x).expect("pixel");
                    (p[2], p[1], p[0]) == (c.0, c.1, c.2)
                })
            })
        };
        // Both colours are in the legend strip, where no data is drawn...
        assert!(has(OKABE_ITO[0], 30..strip) && has(OKABE_ITO[1], 30..strip));
        // ...and both curves in the panels below it.
        assert!(has(OKABE_ITO[0], strip..img.rows()) && has(OKABE_ITO[1], strip..img.rows()));
    }
}
