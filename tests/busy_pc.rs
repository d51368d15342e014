//! Issue 12's acceptance on the simulated rig: a busy PC slows the daemon
//! but never starves its link, and fast dry-runs are deterministic.
//! - real-time dry-runs beside two CPU-bound loops (one per core) complete,
//!   and the MCU saw no host silence of 100 ms or more;
//! - three fast dry-runs side by side complete, and two of the same inputs
//!   (profile, fault seed) record byte for byte the same rig: the MCU
//!   columns of `telemetry.csv`, `truth.csv`, `tracking.csv`, `frame_times.csv`.
//!
//! `scripts/busy-pc` runs the longer version (10 real-time runs in a row).
//! The two runs beside busy loops are left out of the README's test command
//! (they load the whole machine for a minute); CI runs them as a step of its
//! own: `cargo test --release --test busy_pc -- --ignored`.

mod common;

use common::{run_dir, summary, BusyLoops};

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// The paper rig observed for half an orbit, and a 3.6 s constant-speed descent.
fn inputs(dir: &Path) -> (PathBuf, PathBuf) {
    (common::short_config(dir, 0.5), common::descent(dir, 3.6))
}

fn dry_run(dir: &Path, name: &str, extra: &[&str]) -> Command {
    let (cfg, profile) = inputs(dir);
    let mut c = common::dry_run_command(&cfg, &profile, &dir.join("runs"), name);
    c.args(extra);
    c
}

/// What a failed run leaves to explain it: the simulator's log (its late
/// passes), the daemon's warnings and errors, and the MCU's view of the link.
fn diagnosis(dir: &Path) -> String {
    let sim = std::fs::read_to_string(dir.join("sim.log")).unwrap_or_default();
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap_or_default();
    let warnings: Vec<&str> = events
        .lines()
        .filter(|l| l.contains("\"WARN\"") || l.contains("\"ERROR\""))
        .collect();
    format!(
        "sim.log:\n{sim}\nwarnings and errors:\n{}\nmcu_link: {}",
        warnings.join("\n"),
        std::fs::read_to_string(dir.join("mcu_link.json")).unwrap_or_default()
    )
}

/// The most time the hypervisor took from the host's serial thread in one
/// late pass of it (the daemon logs each pass of 40 ms or more) [ms].
fn stolen_from_the_serial_thread_ms(dir: &Path) -> f64 {
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap_or_default();
    events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["fields"]["message"] == "the serial thread ran late")
        .filter_map(|e| e["fields"]["stolen_ms"].as_f64())
        .fold(0.0, f64::max)
}

#[test]
#[ignore = "busy-PC acceptance, a CI step of its own: `cargo test --release --test busy_pc -- --ignored`"]
fn real_time_dry_runs_beside_two_busy_loops_complete_and_the_mcu_never_misses_the_host() {
    let _one = one_at_a_time();
    let tmp = tempfile::tempdir().expect("tmp");
    let _busy = BusyLoops::start(2);
    for k in 0..2 {
        let o = dry_run(tmp.path(), &format!("busy{k}"), &[]).output().expect("run");
        let dir = run_dir(&o);
        let s = summary(&dir);
        assert_eq!(
            s["status"],
            "completed",
            "{}: {}\n{}",
            dir.display(),
            s["reason"],
            diagnosis(&dir)
        );
        let link = &s["mcu_link"];
        // The host's silence as a real MCU would see it: the simulator's own
        // stalls (a vCPU the hypervisor froze, see the simulator's log) left out.
        let awake = link["longest_host_silence_awake_ms"].as_f64().expect("silence");
        let worst = link["longest_host_silence_ms"].as_f64().expect("silence");
        // Likewise the host's: time the hypervisor took from the vCPU its
        // serial thread ran on (no program in a VM can help that; a lab PC has none).
        let stolen = stolen_from_the_serial_thread_ms(&dir);
        assert!(
            awake - stolen < 100.0,
            "{}: the MCU saw the host silent {awake} ms ({stolen} ms of it stolen by the hypervisor)\n{}",
            dir.display(),
            diagnosis(&dir)
        );
        assert!(link["host_gaps"].as_u64().expect("count") > 100, "{link}");
        eprintln!(
            "busy PC, real time: host silences on the MCU p50 {} / p99 {} / max {awake:.1} ms \
             ({worst:.1} ms with the simulator's own stalls, at most {} ms; \
             {stolen:.0} ms stolen from the host's serial thread by the hypervisor)",
            link["host_gap_ms"][0], link["host_gap_ms"][1], link["longest_loop_gap_ms"]
        );
    }
}

#[test]
fn three_fast_dry_runs_side_by_side_complete_and_the_same_inputs_record_the_same_rig() {
    let _one = one_at_a_time();
    let tmp = tempfile::tempdir().expect("tmp");
    // Stalled reel steps and dropped camera frames, from one seed: the same in both runs.
    let faults = [
        "--fast",
        "--sim-stall-rate",
        "0.0005",
        "--sim-drop-frame-rate",
        "0.05",
        "--sim-seed",
        "7",
    ];
    let children: Vec<_> = ["a", "b", "c"]
        .iter()
        .map(|n| {
            let extra: Vec<&str> = if *n == "c" { vec!["--fast"] } else { faults.to_vec() };
            dry_run(tmp.path(), n, &extra).spawn().expect("spawn")
        })
        .collect();
    let dirs: Vec<PathBuf> = children
        .into_iter()
        .map(|c| {
            let o = c.wait_with_output().expect("wait");
            let dir = run_dir(&o);
            let s = summary(&dir);
            assert_eq!(s["status"], "completed", "{}: {}", dir.display(), s["reason"]);
            dir
        })
        .collect();
    let read = |d: &Path, f: &str| std::fs::read_to_string(d.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
    for file in ["truth.csv", "tracking.csv", "frame_times.csv"] {
        assert!(
            read(&dirs[0], file) == read(&dirs[1], file),
            "{file} differs between two runs of the same inputs"
        );
    }
    // telemetry.csv: every column but the first (host arrival time) is the MCU's.
    let mcu_columns = |d: &Path| -> Vec<String> {
        read(d, "telemetry.csv")
            .lines()
            .map(|l| l.split_once(',').map_or(String::new(), |(_, rest)| rest.to_string()))
            .collect()
    };
    let (a, b) = (mcu_columns(&dirs[0]), mcu_columns(&dirs[1]));
    assert!(a.len() > 400, "{} telemetry rows", a.len());
    assert!(
        a == b,
        "telemetry's MCU columns differ between two runs of the same inputs"
    );
    // The faults did happen, and the third run (no faults) differs: the comparison can fail.
    assert!(read(&dirs[0], "tracking.csv") != read(&dirs[2], "tracking.csv"));
    let gaps = summary(&dirs[0])["camera"]["gaps"].as_array().map_or(0, Vec::len);
    assert!(gaps > 0, "no dropped frame recorded");
}

#[test]
fn a_200_ms_stall_of_the_host_process_mid_transit_is_bridged_by_the_queued_motion() {
    let _one = one_at_a_time();
    let tmp = tempfile::tempdir().expect("tmp");
    let mut cmd = dry_run(tmp.path(), "stall", &[]);
    let mut child = common::logging_phases(&mut cmd).spawn().expect("spawn");
    let stderr = common::Stderr::of(&mut child);
    let pid = child.id().to_string();
    // The stall comes inside the transit.
    stderr.wait_for("phase=Transit", std::time::Duration::from_secs(60));
    let signal = |s: &str| {
        let ok = Command::new("kill").args([s, &pid]).status().expect("kill");
        assert!(ok.success(), "kill {s}");
    };
    signal("-STOP");
    std::thread::sleep(std::time::Duration::from_millis(200));
    signal("-CONT");
    let o = child.wait_with_output().expect("wait");
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "completed", "{}: {}", dir.display(), s["reason"]);
    let silence = s["mcu_link"]["longest_host_silence_ms"].as_f64().expect("silence");
    assert!(
        (200.0..250.0).contains(&silence),
        "the MCU saw the stall as {silence} ms of silence (its watchdog is 250 ms)"
    );
    let ahead = s["timing"]["min_queue_ahead_ms"].as_f64().expect("ahead");
    assert!(ahead > 250.0, "only {ahead} ms of motion queued at worst");
    eprintln!("200 ms host stall: MCU saw {silence:.1} ms of silence; motion queued ahead at least {ahead:.0} ms");
}

#[test]
#[ignore = "busy-PC acceptance, a CI step of its own: `cargo test --release --test busy_pc -- --ignored`"]
fn a_real_time_dry_run_on_the_firmware_in_qemu_beside_two_busy_loops_completes() {
    let _one = one_at_a_time();
    let image = common::qemu_image();
    let tmp = tempfile::tempdir().expect("tmp");
    let _busy = BusyLoops::start(2);
    let args = ["--mcu", "qemu", "--qemu-firmware", image.to_str().expect("utf8")];
    let o = dry_run(tmp.path(), "qemu-busy", &args).output().expect("run");
    let dir = run_dir(&o);
    let s = summary(&dir);
    assert_eq!(s["status"], "completed", "{}: {}", dir.display(), s["reason"]);
    eprintln!(
        "QEMU beside two busy loops: completed, release {} ms from its schedule",
        s["timing"]["release_error_ms"]
    );
}
