//! `tetherlab campaign`: reproducible from its seed whatever the thread
//! count, and the files it writes. Issue 25: shares 2, 4 and 7 of a
//! campaign give the rows of the whole (in process). Through the CLI (left
//! out of the README's test command; CI runs them,
//! `cargo test --release --test campaign -- --ignored`): a campaign in shards
//! (`campaign --shard K/N`) merged by `campaign merge` gives the rows one
//! process writes, byte for byte, for 2, 4 and 7 shards; the merge refuses
//! shards of another seed, overlapping shares, a missing share and a shard
//! that did not finish, naming what; a design sweep (`--design FILE`) runs
//! every case on every design and shards the same way.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tetherlab::campaign::{run, Campaign, Case, Mismatch, Outcome, Strategy};
use tetherlab::closed_loop::LoopConfig;
use tetherlab::dynamics::RigParams;

fn campaign(draws: usize, seed: u64) -> Campaign {
    Campaign {
        nominal: RigParams::default(),
        cases: vec![Case::paper()[0], Case::paper()[5]],
        draws,
        seed,
        mismatch: Mismatch::default(),
        loop_cfg: LoopConfig::default(),
    }
}

/// The outcomes without the wall-clock solve times.
fn deterministic(v: &[Outcome]) -> Vec<Outcome> {
    v.iter()
        .cloned()
        .map(|mut o| {
            o.solve_max_ms = 0.0;
            o
        })
        .collect()
}

fn on(threads: usize, c: &Campaign) -> Vec<Outcome> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| run(c, &|_| {})).expect("campaign")
}

#[test]
fn a_seed_gives_the_same_campaign_on_one_thread_or_two_and_another_seed_another() {
    let c = campaign(2, 11);
    let one = on(1, &c);
    let two = on(2, &c);
    assert_eq!(one.len(), 2 * 2 * Strategy::ALL.len());
    assert_eq!(deterministic(&one), deterministic(&two));
    let other = on(2, &campaign(2, 12));
    assert_ne!(deterministic(&one), deterministic(&other));
    // A campaign of one case draws the same rigs as one of several.
    let single = Campaign {
        cases: vec![Case::paper()[5]],
        ..campaign(2, 11)
    };
    let alone = on(2, &single);
    let label = Case::paper()[5].label();
    let within: Vec<_> = deterministic(&one).into_iter().filter(|o| o.case == label).collect();
    assert_eq!(deterministic(&alone), within);
    // Every strategy ran, and the closed loop re-planned.
    assert!(
        one.iter().all(|o| o.aborted.is_none() && o.th1_tf_rad.is_finite()),
        "{one:?}"
    );
    assert!(one
        .iter()
        .filter(|o| o.strategy == Strategy::ClosedLoop)
        .all(|o| o.replans_accepted > 5));
}

#[test]
fn shares_2_4_and_7_of_a_campaign_give_the_rows_of_the_whole() {
    use tetherlab::campaign::{run_share, Share};
    // One case, seven draws; a closed loop that re-plans every 2 s keeps it cheap.
    let c = Campaign {
        cases: vec![Case::paper()[0]],
        loop_cfg: LoopConfig {
            replan_period_s: 2.0,
            ..LoopConfig::default()
        },
        ..campaign(7, 9)
    };
    let whole = deterministic(&on(2, &c));
    assert_eq!(whole.len(), 7 * Strategy::ALL.len());
    for n in [2, 4, 7] {
        let mut merged: Vec<Outcome> = (1..=n)
            .flat_map(|k| run_share(&c, &[], Share { k, n }, &|_| {}).expect("a share"))
            .collect();
        merged.sort_by(|a, b| (&a.case, a.draw, a.strategy).cmp(&(&b.case, b.draw, b.strategy)));
        assert_eq!(deterministic(&merged), whole, "{n} shares");
    }
}

#[test]
fn the_cli_writes_the_table_the_figure_the_rows_and_the_summary() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args([
            "campaign",
            "--draws",
            "2",
            "--seed",
            "5",
            "--case",
            "descent-1",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .expect("runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("descent-1: closed-loop median residual"), "{stdout}");
    let csv = std::fs::read_to_string(dir.path().join("campaign.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 1 + 2 * 4, "{csv}");
    assert!(csv.starts_with("case,draw,strategy,th1_tf_rad"), "{csv}");
    let md = std::fs::read_to_string(dir.path().join("campaign.md")).expect("md");
    assert!(md.contains("| descent-1 | closed-loop | 2 |"), "{md}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("campaign.json")).expect("json")).expect("parse");
    assert_eq!(json["draws_per_case"], 2);
    assert!(json["accepted"].is_boolean());
    let png = std::fs::read(dir.path().join("campaign.png")).expect("png");
    assert!(png.starts_with(b"\x89PNG") && png.len() > 10_000, "{}", png.len());
    assert!(!dir.path().join("campaign.partial.csv").exists());
    // A bad case is named.
    let bad = Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args(["campaign", "--draws", "1", "--case", "sideways-1", "--out"])
        .arg(dir.path())
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success() && err.contains("--case sideways-1: no such case"),
        "{err}"
    );
}

/// One case; seven draws are as many (case, draw) pairs as the most shards tested.
const SHARDED: [&str; 5] = ["campaign", "--case", "descent-0.6", "--threads", "1"];

fn sharded(out: &Path, seed: &str, shard: Option<&str>, draws: &str) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    c.args(SHARDED)
        .args(["--draws", draws, "--seed", seed, "--out"])
        .arg(out);
    if let Some(s) = shard {
        c.args(["--shard", s]);
    }
    let o = c.output().expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn merge(dirs: &[PathBuf], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args(["campaign", "merge"])
        .args(dirs)
        .arg("--out")
        .arg(out)
        .output()
        .expect("runs")
}

fn shards(root: &Path, seed: &str, n: usize, draws: &str) -> Vec<PathBuf> {
    (1..=n)
        .map(|k| {
            let dir = root.join(format!("seed{seed}-{k}of{n}"));
            sharded(&dir, seed, Some(&format!("{k}/{n}")), draws);
            dir
        })
        .collect()
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
#[ignore = "a campaign in shards through the CLI, 20 s: CI runs it as a step of its own"]
fn merged_shards_give_the_rows_one_process_writes() {
    let tmp = tempfile::tempdir().expect("tmp");
    let whole = tmp.path().join("whole");
    sharded(&whole, "9", None, "7");
    let rows = read(&whole.join("campaign.csv"));
    assert_eq!(rows.lines().count(), 1 + 7 * 4, "{rows}");
    for n in [2, 4, 7] {
        let dirs = shards(tmp.path(), "9", n, "7");
        let share_rows: usize = dirs
            .iter()
            .map(|d| read(&d.join("campaign.csv")).lines().count() - 1)
            .sum();
        assert_eq!(share_rows, 7 * 4, "{n} shares hold every row once");
        let merged = tmp.path().join(format!("merged{n}"));
        let o = merge(&dirs, &merged);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert_eq!(read(&merged.join("campaign.csv")), rows, "{n} shards");
        assert_eq!(
            read(&merged.join("campaign.md")),
            read(&whole.join("campaign.md")),
            "{n} shards' table"
        );
        assert!(std::fs::read(merged.join("campaign.png"))
            .expect("png")
            .starts_with(b"\x89PNG"));
        let timing = read(&merged.join("campaign.timing.csv"));
        assert_eq!(timing.lines().count(), 1 + 7 * 4, "every row's solve time");
    }
}

#[test]
#[ignore = "a campaign in shards through the CLI, 20 s: CI runs it as a step of its own"]
fn the_merge_refuses_what_is_not_one_whole_finished_campaign() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = shards(tmp.path(), "3", 2, "2");
    let b = shards(tmp.path(), "4", 2, "2");
    let out = tmp.path().join("out");
    let refused = |dirs: &[PathBuf], what: &[&str]| {
        let o = merge(dirs, &out);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "merged: {dirs:?}");
        for w in what {
            assert!(err.contains(w), "`{w}` not in: {err}");
        }
    };
    refused(&[a[0].clone(), b[1].clone()], &["seeds differ", "3 against 4"]);
    refused(&[a[0].clone(), a[0].clone()], &["both share 1/2", "overlap"]);
    refused(&[a[1].clone()], &["shares [1] of 2 are missing"]);
    refused(&[tmp.path().to_path_buf()], &["not a campaign shard", "shard.json"]);
    // A shard cut short: its rows so far in campaign.partial.csv, no campaign.csv.
    let cut = tmp.path().join("cut");
    std::fs::create_dir(&cut).expect("dir");
    std::fs::copy(a[1].join("shard.json"), cut.join("shard.json")).expect("copy");
    let rows = read(&a[1].join("campaign.csv"));
    let header: Vec<&str> = rows.lines().take(1).collect();
    std::fs::write(cut.join("campaign.partial.csv"), header.join("\n") + "\n").expect("write");
    refused(
        &[a[0].clone(), cut.clone()],
        &["did not finish", "1 of its 1 draws are missing", "descent-0.6 draw 1"],
    );
}

#[test]
#[ignore = "a campaign in shards through the CLI, 20 s: CI runs it as a step of its own"]
fn a_design_sweep_runs_every_case_on_every_design_and_shards_the_same_way() {
    let tmp = tempfile::tempdir().expect("tmp");
    let design = tmp.path().join("design.toml");
    std::fs::write(&design, "l_m = [0.3, 0.4, 0.5]\n").expect("write");
    let sweep = |out: &Path, shard: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
        c.args([
            "campaign",
            "--draws",
            "1",
            "--case",
            "descent-0.6",
            "--seed",
            "2",
            "--design",
        ])
        .arg(&design)
        .arg("--out")
        .arg(out);
        if let Some(s) = shard {
            c.args(["--shard", s]);
        }
        let o = c.output().expect("runs");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let whole = tmp.path().join("whole");
    sweep(&whole, None);
    let rows = read(&whole.join("campaign.csv"));
    let cases: std::collections::BTreeSet<&str> = rows.lines().skip(1).filter_map(|l| l.split(',').next()).collect();
    let want: std::collections::BTreeSet<&str> =
        ["l_m=0.3/descent-0.6", "l_m=0.4/descent-0.6", "l_m=0.5/descent-0.6"].into();
    assert_eq!(cases, want, "{rows}");
    assert_eq!(rows.lines().count(), 1 + 3 * 4);
    let md = read(&whole.join("campaign.md"));
    assert!(want.iter().all(|c| md.contains(c)), "{md}");
    let dirs: Vec<PathBuf> = (1..=2)
        .map(|k| {
            let d = tmp.path().join(format!("s{k}"));
            sweep(&d, Some(&format!("{k}/2")));
            d
        })
        .collect();
    let merged = tmp.path().join("merged");
    let o = merge(&dirs, &merged);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(read(&merged.join("campaign.csv")), rows);
    // A bad design file is named with its key.
    std::fs::write(&design, "tether = [0.3]\n").expect("write");
    let o = Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args(["campaign", "--draws", "1", "--design"])
        .arg(&design)
        .arg("--out")
        .arg(tmp.path().join("bad"))
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("`tether` is not a parameter"),
        "{err}"
    );
}
