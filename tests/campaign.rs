//! `tetherlab campaign`: reproducible from its seed whatever the thread
//! count, and the files it writes.

use std::process::Command;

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
