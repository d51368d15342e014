//! `tetherlab campaign`: the Monte Carlo of four strategies over the simulated rig.

use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::{bail, Context};
use clap::{Args, Subcommand};

use tetherlab::campaign::{self, Campaign, Case, Mismatch, Outcome, Share, Summary};

/// The wall-clock solve times, beside the reproducible rows.
const TIMING: &str = "campaign.timing.csv";
use tetherlab::closed_loop::LoopConfig;
use tetherlab::dynamics::{ModelParams, RigParams};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    command: Option<CampaignCommand>,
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
    /// A sweep over rig designs: a TOML of grids over the nominal rig's
    /// parameters (`l_m = [0.3, 0.4, 0.5]`); every combination is a design,
    /// and every case runs on each (rows `design/case`).
    #[arg(long, value_name = "FILE")]
    design: Option<PathBuf>,
    /// Run only the K-th of N shares of the (case, draw) pairs (dealt
    /// round-robin); `campaign merge` joins the N directories into the
    /// campaign one process writes.
    #[arg(long, value_name = "K/N", value_parser = Share::parse)]
    shard: Option<Share>,
    /// Directory for campaign.csv, campaign.md, campaign.json and campaign.png.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum CampaignCommand {
    /// Merge the directories of a campaign's shards (`--shard K/N`) into
    /// campaign.csv, .md, .json and .png, as one process writes them.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
struct MergeArgs {
    /// Every shard's `--out` directory.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Directory for the merged campaign.
    #[arg(long)]
    out: PathBuf,
}

/// Runs the campaign into `--out`: campaign.csv (sorted), campaign.md,
/// campaign.png and campaign.json, then one line per finding.
pub fn run(a: CampaignArgs) -> anyhow::Result<()> {
    if let Some(CampaignCommand::Merge(m)) = a.command {
        return merge(&m);
    }
    let out = a.out.clone().context("--out is required")?;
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
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let c = Campaign {
        nominal,
        cases,
        draws: a.draws,
        seed: a.seed,
        mismatch: Mismatch::default(),
        loop_cfg: LoopConfig::default(),
    };
    if let Some(d) = a.draw {
        anyhow::ensure!(
            a.design.is_none(),
            "--draw studies one draw of the nominal rig: not with --design"
        );
        return study(&c, d, &out);
    }
    let designs = match &a.design {
        Some(p) => campaign::design::load(p, &c.nominal)?,
        None => Vec::new(),
    };
    let share = a.shard.unwrap_or(Share::WHOLE);
    let manifest = campaign::shard::manifest(&c, &designs, share);
    write_manifest(&manifest, &out)?;
    let partial = Partial::create(&out)?;
    let total = share.pairs(manifest.cases.len(), c.draws).len();
    let bar = indicatif::ProgressBar::new(total as u64);
    let started = tetherlab::clock::Stopwatch::start();
    let outcomes = campaign::run_share(&c, &designs, share, &|o| {
        partial.append(o);
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    write_rows(&outcomes, &out)?;
    partial.remove();
    let summary = campaign::summarise(&outcomes);
    write_report(&summary, &out)?;
    let settings = serde_json::json!({ "draws_per_case": c.draws, "seed": c.seed, "mismatch": c.mismatch, "loop": c.loop_cfg, "shard": share, "threads": rayon::current_num_threads(), "wall_s": wall_s });
    write_json(settings, &summary, &out.join("campaign.json"))?;
    if share != Share::WHOLE {
        println!(
            "share {}/{} of the campaign: {total} of its {} (case, draw) pairs; merge with `tetherlab campaign merge DIR... --out DIR`",
            share.k,
            share.n,
            manifest.cases.len() * c.draws
        );
    }
    let timing = format!("in {wall_s:.0} s on {} threads", rayon::current_num_threads());
    print_findings(&summary, total, &timing, &out);
    Ok(())
}

/// `campaign merge`: the shards' rows, checked to be the whole of one
/// campaign, into the files one process writes.
fn merge(m: &MergeArgs) -> anyhow::Result<()> {
    let (manifest, outcomes) = campaign::shard::merge(&m.dirs)?;
    std::fs::create_dir_all(&m.out).with_context(|| format!("cannot create {}", m.out.display()))?;
    write_manifest(&manifest, &m.out)?;
    write_rows(&outcomes, &m.out)?;
    merge_timing(&m.dirs, &m.out)?;
    let summary = campaign::summarise(&outcomes);
    write_report(&summary, &m.out)?;
    let mut wall_s = Vec::new();
    for d in &m.dirs {
        let j: serde_json::Value = std::fs::read_to_string(d.join("campaign.json"))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        wall_s.push(j["wall_s"].as_f64());
    }
    let settings = serde_json::json!({
        "draws_per_case": manifest.draws_per_case,
        "seed": manifest.seed,
        "mismatch": manifest.settings["mismatch"],
        "loop": manifest.settings["loop"],
        "merged_from": m.dirs,
        "shard_wall_s": wall_s,
    });
    write_json(settings, &summary, &m.out.join("campaign.json"))?;
    let pairs = manifest.cases.len() * manifest.draws_per_case;
    println!("merged {} shards: {pairs} (case, draw) pairs", m.dirs.len());
    let shard_s: f64 = wall_s.iter().flatten().sum();
    let timing = format!("in {shard_s:.0} s of the shards' wall time, added");
    print_findings(&summary, pairs, &timing, &m.out);
    Ok(())
}

/// campaign.csv (sorted rows) and campaign.timing.csv (the wall-clock solve times).
fn write_rows(outcomes: &[Outcome], out: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(out.join("campaign.csv"))?;
    for o in outcomes {
        w.serialize(o)?;
    }
    w.flush()?;
    let mut t = csv::Writer::from_path(out.join(TIMING))?;
    t.write_record(["case", "draw", "strategy", "solve_max_ms"])?;
    for o in outcomes {
        t.write_record([
            o.case.clone(),
            o.draw.to_string(),
            o.strategy.name().to_string(),
            o.solve_max_ms.to_string(),
        ])?;
    }
    t.flush()?;
    Ok(())
}

/// The shards' campaign.timing.csv, one after the other.
fn merge_timing(dirs: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(out.join(TIMING))?;
    w.write_record(["case", "draw", "strategy", "solve_max_ms"])?;
    for d in dirs {
        let Ok(mut r) = csv::Reader::from_path(d.join(TIMING)) else {
            continue;
        };
        for rec in r.records() {
            w.write_record(&rec.with_context(|| format!("{}", d.join(TIMING).display()))?)?;
        }
    }
    w.flush()?;
    Ok(())
}

fn write_report(summary: &Summary, out: &Path) -> anyhow::Result<()> {
    campaign::write_table(summary, &out.join("campaign.md"))?;
    campaign::write_figure(summary, &out.join("campaign.png"))
}

/// shard.json, before anything runs: what this directory is a share of.
fn write_manifest(m: &campaign::Manifest, out: &Path) -> anyhow::Result<()> {
    let path = out.join(campaign::shard::MANIFEST);
    std::fs::write(&path, serde_json::to_string_pretty(m)?).with_context(|| format!("cannot write {}", path.display()))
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
fn write_json(mut json: serde_json::Value, summary: &Summary, path: &Path) -> anyhow::Result<()> {
    json["accepted"] = serde_json::json!(summary.accepted());
    json["summary"] = serde_json::to_value(summary)?;
    let mut f = File::create(path)?;
    f.write_all(serde_json::to_string_pretty(&json)?.as_bytes())?;
    Ok(())
}

/// Closed loop against open loop per case, the strategies that violated or
/// aborted, the totals (`total` draws, and how long they took) and the acceptance.
fn print_findings(summary: &Summary, total: usize, timing: &str, out: &Path) {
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
        "{total} draws x 4 strategies {timing}; table {}, figure {}",
        out.join("campaign.md").display(),
        out.join("campaign.png").display()
    );
    if !summary.accepted() {
        println!("acceptance NOT met: closed loop's medians must be at most 50 % of open loop's, with no run violating a limit or aborting");
    }
}
