//! `tetherlab campaign`: the Monte Carlo of four strategies over the simulated rig.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{bail, Context};
use clap::Args;

use tetherlab::campaign::{self, Campaign, Case, Mismatch, Outcome, Summary};
use tetherlab::closed_loop::LoopConfig;
use tetherlab::dynamics::{ModelParams, RigParams};

#[derive(Debug, Args)]
pub struct CampaignArgs {
    /// Draws per case (the acceptance uses 200).
    #[arg(long, default_value_t = 200)]
    draws: usize,
    /// Seed: the same seed gives the same campaign, whatever the thread count.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Only these cases (repeatable), e.g. `descent-0.6`; default: the paper's six.
    #[arg(long = "case", value_name = "CASE")]
    cases: Vec<String>,
    /// The nominal rig model (a `--params` TOML); default: the paper's rig.
    #[arg(long)]
    params: Option<PathBuf>,
    /// Worker threads; default: one per core.
    #[arg(long)]
    threads: Option<usize>,
    /// Study one draw instead: its four outcomes of each case
    /// (draw-N.csv) and every closed-loop re-plan (draw-N-CASE.jsonl),
    /// the same rig as draw N of a whole campaign with this seed.
    #[arg(long, value_name = "N")]
    draw: Option<usize>,
    /// Directory for campaign.csv, campaign.md, campaign.json and campaign.png.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the campaign into `--out`: campaign.csv (sorted), campaign.md,
/// campaign.png and campaign.json, then one line per finding.
pub fn run(a: CampaignArgs) -> anyhow::Result<()> {
    let nominal = nominal(a.params.as_deref())?;
    if a.draws == 0 {
        bail!("--draws 0: expected at least 1 draw per case");
    }
    let cases = cases(&a.cases)?;
    if let Some(n) = a.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n.max(1))
            .build_global()
            .context("--threads")?;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let c = Campaign {
        nominal,
        cases,
        draws: a.draws,
        seed: a.seed,
        mismatch: Mismatch::default(),
        loop_cfg: LoopConfig::default(),
    };
    if let Some(d) = a.draw {
        return study(&c, d, &a.out);
    }
    let partial = Partial::create(&a.out)?;
    let total = c.cases.len() * c.draws;
    let bar = indicatif::ProgressBar::new(total as u64);
    let started = tetherlab::clock::Stopwatch::start();
    let outcomes = campaign::run(&c, &|o| {
        partial.append(o);
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    let mut w = csv::Writer::from_path(a.out.join("campaign.csv"))?;
    for o in &outcomes {
        w.serialize(o)?;
    }
    w.flush()?;
    partial.remove();
    let summary = campaign::summarise(&outcomes);
    campaign::write_table(&summary, &a.out.join("campaign.md"))?;
    campaign::write_figure(&summary, &a.out.join("campaign.png"))?;
    write_json(&c, wall_s, &summary, &a.out.join("campaign.json"))?;
    print_findings(&summary, total, wall_s, &a.out);
    Ok(())
}

/// `--draw N`: one draw of each case, its outcomes and re-plan records.
fn study(c: &Campaign, d: usize, out: &Path) -> anyhow::Result<()> {
    let studied = campaign::study_draw(c, d)?;
    let csv_path = out.join(format!("draw-{d}.csv"));
    let mut w = csv::Writer::from_path(&csv_path).with_context(|| format!("cannot create {}", csv_path.display()))?;
    for (case, (outcomes, records)) in c.cases.iter().zip(&studied) {
        for o in outcomes {
            w.serialize(o)?;
            println!(
                "{} draw {d} {}: residual th1 {:.2} mrad, th2 {:.2} mrad",
                o.case,
                o.strategy.name(),
                1e3 * o.residual1_rad,
                1e3 * o.residual2_rad
            );
        }
        let path = out.join(format!("draw-{d}-{}.jsonl", case.label()));
        let mut f =
            std::io::BufWriter::new(File::create(&path).with_context(|| format!("cannot create {}", path.display()))?);
        for r in records {
            serde_json::to_writer(&mut f, r)?;
            writeln!(f)?;
        }
        f.flush()?;
        println!("{}: {} re-plans in {}", case.label(), records.len(), path.display());
    }
    w.flush()?;
    Ok(())
}

/// The nominal rig model: `--params` (which must be a rig's), else the paper's rig.
fn nominal(params: Option<&Path>) -> anyhow::Result<RigParams> {
    Ok(match params {
        Some(p) => match ModelParams::load(p)? {
            ModelParams::Rig(r) => r,
            ModelParams::Orbit(_) => bail!("{}: expected a rig model (model = \"rig\")", p.display()),
        },
        None => RigParams::default(),
    })
}

/// The cases named by `--case` (in the order given), or the paper's six.
fn cases(names: &[String]) -> anyhow::Result<Vec<Case>> {
    let all = Case::paper();
    if names.is_empty() {
        return Ok(all);
    }
    names
        .iter()
        .map(|c| {
            all.iter().find(|k| &k.label() == c).copied().with_context(|| {
                let names: Vec<String> = all.iter().map(Case::label).collect();
                format!("--case {c}: no such case; the cases are {}", names.join(", "))
            })
        })
        .collect()
}

/// campaign.partial.csv: each draw's rows are appended and flushed as it
/// finishes, so an interrupted campaign keeps what it ran (in completion
/// order; campaign.csv is sorted). Removed once campaign.csv is written.
struct Partial {
    path: PathBuf,
    writer: Mutex<csv::Writer<File>>,
}

impl Partial {
    fn create(out: &Path) -> anyhow::Result<Self> {
        let path = out.join("campaign.partial.csv");
        let file = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        Ok(Self {
            path,
            writer: Mutex::new(csv::Writer::from_writer(file)),
        })
    }

    /// Appends one draw's rows; a failed write loses only them, not the campaign.
    fn append(&self, rows: &[Outcome]) {
        let mut w = self.writer.lock().unwrap_or_else(|e| e.into_inner());
        for row in rows {
            let _ = w.serialize(row);
        }
        let _ = w.flush();
    }

    fn remove(self) {
        drop(self.writer);
        std::fs::remove_file(&self.path).ok();
    }
}

/// campaign.json: the settings (threads, wall time [s]) and the summary.
fn write_json(c: &Campaign, wall_s: f64, summary: &Summary, path: &Path) -> anyhow::Result<()> {
    let json = serde_json::json!({
        "draws_per_case": c.draws,
        "seed": c.seed,
        "mismatch": c.mismatch,
        "loop": c.loop_cfg,
        "threads": rayon::current_num_threads(),
        "wall_s": wall_s,
        "accepted": summary.accepted(),
        "summary": summary,
    });
    let mut f = File::create(path)?;
    f.write_all(serde_json::to_string_pretty(&json)?.as_bytes())?;
    Ok(())
}

/// Closed loop against open loop per case, the strategies that violated or
/// aborted, the totals (`total` draws in `wall_s` [s]) and the acceptance.
fn print_findings(summary: &Summary, total: usize, wall_s: f64, out: &Path) {
    for (case, r) in &summary.closed_over_open {
        println!(
            "{case}: closed-loop median residual {:.0} % (th1) and {:.0} % (th2) of open-loop optimal's",
            r[0] * 1e2,
            r[1] * 1e2
        );
    }
    for (s, n) in &summary.violated_or_aborted {
        println!("{}: {n} runs violated a limit or aborted", s.name());
    }
    println!(
        "{} draws x 4 strategies in {wall_s:.0} s on {} threads; table {}, figure {}",
        total,
        rayon::current_num_threads(),
        out.join("campaign.md").display(),
        out.join("campaign.png").display()
    );
    if !summary.accepted() {
        println!("acceptance NOT met: closed loop's medians must be at most 50 % of open loop's, with no run violating a limit or aborting");
    }
}
