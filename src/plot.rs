//! PNG plots in the layout of the paper's Figs 7-10: three stacked panels,
//! L1/L, th1 and th2 against time in orbits.

use std::path::Path;

use plotters::prelude::*;

use crate::simulate::Trajectory;

/// One curve set to draw (e.g. a simulated transit, or a planned profile
/// overlaid on the constant-speed one).
#[derive(Debug, Clone, Default)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Time [orbits].
    pub t_orbits: Vec<f64>,
    /// L1 / L [-].
    pub l1_over_l: Vec<f64>,
    /// th1 [deg].
    pub theta1_deg: Vec<f64>,
    /// th2 [deg].
    pub theta2_deg: Vec<f64>,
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

impl Series {
    /// The curves of a simulated trajectory.
    pub fn from_trajectory(label: &str, traj: &Trajectory, l_m: f64, orbit_period_s: f64) -> Self {
        let s = &traj.samples;
        Self {
            label: label.to_owned(),
            t_orbits: s.iter().map(|x| x.t_s / orbit_period_s).collect(),
            l1_over_l: s.iter().map(|x| x.profile.l1_m / l_m).collect(),
            theta1_deg: s.iter().map(|x| x.angles[0].to_degrees()).collect(),
            theta2_deg: s.iter().map(|x| x.angles[1].to_degrees()).collect(),
        }
    }
}

/// Draws the three panels for all `series` into a 900x1000 PNG at `path`.
pub fn plot_panels(path: &Path, title: &str, series: &[Series]) -> Result<(), PlotError> {
    draw(path, title, series).map_err(|e| PlotError {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

fn draw(path: &Path, title: &str, series: &[Series]) -> DrawResult {
    let root = BitMapBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let panels = root.split_evenly((3, 1));
    let t_max = series
        .iter()
        .flat_map(|s| s.t_orbits.iter().copied())
        .fold(0.0_f64, f64::max)
        .max(1e-9);
    type Pick = fn(&Series) -> &Vec<f64>;
    let rows: [(&str, Pick); 3] = [
        ("L1 / L", |s| &s.l1_over_l),
        ("theta1 [deg]", |s| &s.theta1_deg),
        ("theta2 [deg]", |s| &s.theta2_deg),
    ];
    for (panel, (ylabel, pick)) in panels.iter().zip(rows) {
        let (lo, hi) = series
            .iter()
            .flat_map(|s| pick(s).iter().copied())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
        let pad = ((hi - lo) * 0.08).max(1e-6);
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))?;
        chart.configure_mesh().x_desc("t [orbits]").y_desc(ylabel).draw()?;
        for (k, s) in series.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    s.t_orbits.iter().copied().zip(pick(s).iter().copied()),
                    color.stroke_width(2),
                ))?
                .label(s.label.clone())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        if series.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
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
    let panels = root.split_evenly((2, 1));
    let (t0, t1) = (
        s.t_s.first().copied().unwrap_or(0.0),
        s.t_s.last().copied().unwrap_or(1.0).max(1e-9),
    );
    for (p, (name, (raw, filt))) in panels.iter().zip([
        ("theta1 [deg]", (&s.curves[0], &s.curves[1])),
        ("theta2 [deg]", (&s.curves[2], &s.curves[3])),
    ]) {
        let all = raw.iter().chain(filt.iter()).flatten().map(|v| v.to_degrees());
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (-1.0, 1.0) };
        let pad = ((hi - lo) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(p)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1, (lo - pad)..(hi + pad))?;
        chart.configure_mesh().x_desc("t [s]").y_desc(name).draw()?;
        for (curve, color, label) in [
            (raw, RGBColor(170, 170, 170), "raw"),
            (filt, RGBColor(200, 30, 30), "filtered"),
        ] {
            let mut first = true;
            for run in split_runs(&s.t_s, curve) {
                let series = chart.draw_series(LineSeries::new(run, color.stroke_width(2)))?;
                if first {
                    series
                        .label(label)
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
                    first = false;
                }
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn split_runs(t: &[f64], y: &[Option<f64>]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for (ti, yi) in t.iter().zip(y) {
        match yi {
            Some(v) => runs.last_mut().map(|r| r.push((*ti, v.to_degrees()))).unwrap_or(()),
            None => runs.push(Vec::new()),
        }
    }
    runs.into_iter().filter(|r| !r.is_empty()).collect()
}
