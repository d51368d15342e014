//! The campaign's table, summary and figure.

use std::fmt::Write as _;
use std::path::Path;

use plotters::prelude::*;
use serde::Serialize;

use super::{Outcome, Strategy};

/// Median, p90 and worst of one quantity [rad].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Largest.
    pub worst: f64,
}

/// One strategy on one case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// Case label.
    pub case: String,
    /// Strategy.
    pub strategy: Strategy,
    /// Draws that ran.
    pub runs: usize,
    /// Draws that could not run.
    pub aborted: usize,
    /// Draws whose executed profile broke a limit or the tension bound.
    pub violated: usize,
    /// |th1(tf)|.
    pub th1_tf: Spread,
    /// |th2(tf)|.
    pub th2_tf: Spread,
    /// Residual amplitude of th1 over 2 orbits after arrival.
    pub residual1: Spread,
    /// Residual amplitude of th2.
    pub residual2: Spread,
}

/// The campaign's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// One row per case and strategy.
    pub rows: Vec<Row>,
    /// Per case: the closed loop's median residual over open-loop optimal's, `[th1, th2]`.
    pub closed_over_open: Vec<(String, [f64; 2])>,
    /// Runs that violated a limit or aborted, per strategy.
    pub violated_or_aborted: Vec<(Strategy, usize)>,
}

impl Summary {
    /// The acceptance: in every case both medians at least 50 % below
    /// open loop's, and no run of any strategy violated a limit or aborted.
    pub fn accepted(&self) -> bool {
        let cut = self.closed_over_open.iter().all(|(_, r)| r[0] <= 0.5 && r[1] <= 0.5);
        let clean = self.violated_or_aborted.iter().all(|&(_, n)| n == 0);
        cut && clean && !self.closed_over_open.is_empty()
    }
}

/// The table's figures from the outcomes.
pub fn summarise(outcomes: &[Outcome]) -> Summary {
    let mut cases: Vec<String> = outcomes.iter().map(|o| o.case.clone()).collect();
    cases.dedup();
    let mut rows = Vec::new();
    for case in &cases {
        for s in Strategy::ALL {
            let of: Vec<&Outcome> = outcomes.iter().filter(|o| &o.case == case && o.strategy == s).collect();
            let ran: Vec<&&Outcome> = of.iter().filter(|o| o.aborted.is_none()).collect();
            let spread = |f: &dyn Fn(&Outcome) -> f64| spread(ran.iter().map(|o| f(o)).collect());
            rows.push(Row {
                case: case.clone(),
                strategy: s,
                runs: ran.len(),
                aborted: of.len() - ran.len(),
                violated: ran.iter().filter(|o| o.violations > 0).count(),
                th1_tf: spread(&|o| o.th1_tf_rad),
                th2_tf: spread(&|o| o.th2_tf_rad),
                residual1: spread(&|o| o.residual1_rad),
                residual2: spread(&|o| o.residual2_rad),
            });
        }
    }
    let closed_over_open = cases
        .iter()
        .map(|case| {
            let get = |s| {
                rows.iter()
                    .find(|r| &r.case == case && r.strategy == s)
                    .expect("every pair")
            };
            let (c, o): (&Row, &Row) = (get(Strategy::ClosedLoop), get(Strategy::OpenLoop));
            (
                case.clone(),
                [
                    c.residual1.median / o.residual1.median,
                    c.residual2.median / o.residual2.median,
                ],
            )
        })
        .collect();
    let violated_or_aborted = Strategy::ALL
        .iter()
        .map(|&s| {
            let n = rows
                .iter()
                .filter(|r| r.strategy == s)
                .map(|r| r.violated + r.aborted)
                .sum();
            (s, n)
        })
        .collect();
    Summary {
        rows,
        closed_over_open,
        violated_or_aborted,
    }
}

fn spread(v: Vec<f64>) -> Spread {
    if v.is_empty() {
        return Spread {
            median: f64::NAN,
            p90: f64::NAN,
            worst: f64::NAN,
        };
    }
    let [median, p90, worst] = crate::quantile::quantiles(v, [0.5, 0.9, 1.0]).map(|q| q.unwrap_or(f64::NAN));
    Spread { median, p90, worst }
}

/// The table as Markdown [mrad].
pub fn write_table(summary: &Summary, path: &Path) -> anyhow::Result<()> {
    let mut s = String::from(
        "| case | strategy | runs | aborted | violated | th1(tf) median / p90 / worst | th2(tf) median / p90 / worst | residual th1 median / p90 / worst | residual th2 median / p90 / worst |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let f = |x: &Spread| format!("{:.2} / {:.2} / {:.2}", x.median * 1e3, x.p90 * 1e3, x.worst * 1e3);
    for r in &summary.rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.case,
            r.strategy.name(),
            r.runs,
            r.aborted,
            r.violated,
            f(&r.th1_tf),
            f(&r.th2_tf),
            f(&r.residual1),
            f(&r.residual2)
        );
    }
    s.push_str("\nAngles in mrad; residual: the largest |theta| over 2 orbits after arrival.\n\n");
    s.push_str("| case | closed-loop median residual / open-loop's, th1 | th2 |\n|---|---|---|\n");
    for (case, r) in &summary.closed_over_open {
        let _ = writeln!(s, "| {case} | {:.3} | {:.3} |", r[0], r[1]);
    }
    s.push_str("\n| strategy | runs that violated a limit or aborted |\n|---|---|\n");
    for (st, n) in &summary.violated_or_aborted {
        let _ = writeln!(s, "| {} | {n} |", st.name());
    }
    std::fs::write(path, s).map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))
}

/// Medians (dots) with p90 (bar top) of the residuals, per case and strategy, on a log scale.
pub fn write_figure(summary: &Summary, path: &Path) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1400, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let cases: Vec<&str> = summary.closed_over_open.iter().map(|(c, _)| c.as_str()).collect();
    let colors = [RGBColor(120, 120, 120), BLUE, RGBColor(0, 150, 0), RED];
    for (k, panel) in panels.iter().enumerate() {
        let pick = |r: &super::report::Row| if k == 0 { r.residual1 } else { r.residual2 };
        let values: Vec<f64> = summary
            .rows
            .iter()
            .flat_map(|r| {
                let s = pick(r);
                [s.median, s.p90]
            })
            .filter(|v| v.is_finite() && *v > 0.0)
            .map(|v| v * 1e3)
            .collect();
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min).max(1e-3) / 2.0;
        let hi = values.iter().copied().fold(0.0, f64::max).max(lo * 10.0) * 2.0;
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!("residual libration of theta{} over 2 orbits [mrad]", k + 1),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..(cases.len() as f64 - 0.5), (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_labels(cases.len())
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 {
                    cases.get(i as usize).map_or(String::new(), |c| (*c).to_string())
                } else {
                    String::new()
                }
            })
            .y_desc("median (dot) and p90 (bar top)")
            .draw()?;
        for (si, s) in Strategy::ALL.iter().enumerate() {
            let color = colors[si];
            let dx = (si as f64 - 1.5) * 0.18;
            let pts: Vec<(f64, Spread)> = cases
                .iter()
                .enumerate()
                .filter_map(|(ci, c)| {
                    summary
                        .rows
                        .iter()
                        .find(|r| r.case == *c && r.strategy == *s)
                        .map(|r| (ci as f64 + dx, pick(r)))
                })
                .filter(|(_, sp)| sp.median.is_finite() && sp.median > 0.0)
                .collect();
            chart
                .draw_series(pts.iter().map(|(x, sp)| {
                    PathElement::new(vec![(*x, sp.median * 1e3), (*x, sp.p90 * 1e3)], color.stroke_width(3))
                }))?
                .label(s.name())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
            chart.draw_series(
                pts.iter()
                    .map(|(x, sp)| Circle::new((*x, sp.median * 1e3), 4, color.filled())),
            )?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerLeft)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
