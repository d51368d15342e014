//! A run's children die with their host (issue 21): `kill -9` of a
//! `tetherlab dry-run` leaves no simulator or QEMU running 1 s later, and the
//! run directory it leaves is reported as interrupted by the commands that
//! read it later.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use common::{descent, short_config};

/// Real-time runs, one at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The processes whose parent is `pid`, from `/proc`.
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Some((_, ppid)) = state_and_parent(child) {
            if ppid == pid {
                out.push(child);
            }
        }
    }
    out
}

/// `(state, parent)` of `pid` from `/proc/<pid>/stat`, if it exists.
fn state_and_parent(pid: u32) -> Option<(char, u32)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name is in parentheses and may hold spaces: fields follow the last ')'.
    let rest = stat.rsplit_once(')')?.1;
    let mut f = rest.split_whitespace();
    let state = f.next()?.chars().next()?;
    Some((state, f.next()?.parse().ok()?))
}

/// A process that still runs: it exists and is not a zombie (a zombie has
/// ended; reaping it is its new parent's business).
fn running(pid: u32) -> bool {
    state_and_parent(pid).is_some_and(|(s, _)| s != 'Z')
}

/// Starts a real-time dry-run with `extra`, kills it with SIGKILL in its
/// transit, and checks that its children end within 1 s and that `replay`
/// reports the run as interrupted.
fn killed_mid_run_leaves_nothing_running(extra: &[&str]) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().expect("tmp");
    let runs = tmp.path().join("runs");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    cmd.arg("dry-run")
        .arg("--config")
        .arg(short_config(tmp.path(), 0.5))
        .arg("--profile")
        .arg(descent(tmp.path(), 3.6))
        .arg("--runs-dir")
        .arg(&runs)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut host = common::logging_phases(&mut cmd).spawn().expect("starts");
    let stderr = common::Stderr::of(&mut host);
    stderr.wait_for("phase=Transit", Duration::from_secs(60));
    let kids = children_of(host.id());
    assert!(!kids.is_empty(), "the dry-run has its simulator as a child");
    host.kill().expect("SIGKILL");
    let _ = host.wait();
    let killed = tetherlab::clock::Stopwatch::start();
    while kids.iter().any(|&k| running(k)) && killed.elapsed() < Duration::from_secs(1) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let left: Vec<String> = kids
        .iter()
        .filter(|&&k| running(k))
        .map(|k| {
            std::fs::read_to_string(format!("/proc/{k}/comm"))
                .unwrap_or_default()
                .trim()
                .to_owned()
        })
        .collect();
    // Leave nothing behind for the next test whatever happened.
    for &k in &kids {
        if running(k) {
            let _ = Command::new("kill").args(["-9", &k.to_string()]).status();
        }
    }
    assert!(
        left.is_empty(),
        "still running 1 s after kill -9 of their host: {left:?}"
    );
    let dir = std::fs::read_dir(&runs)
        .expect("runs")
        .flatten()
        .next()
        .expect("a run directory")
        .path();
    replay_reports_interrupted(&dir, &tmp.path().join("replay"));
}

/// `replay RUN_DIR` says the run was interrupted, in its output and in its summary.
fn replay_reports_interrupted(dir: &Path, out: &Path) {
    let interrupted = tetherlab::daemon::rundir::interrupted(dir).expect("the killed run reads as interrupted");
    assert!(!interrupted.last_record_utc.is_empty());
    let o = Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .arg("replay")
        .arg(dir)
        .arg("--out")
        .arg(out)
        .output()
        .expect("replay runs");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("interrupted"), "replay does not say so: {err}");
    if o.status.success() {
        let s = common::summary(out);
        assert_eq!(
            s["run_interrupted"]["last_record_utc"], interrupted.last_record_utc,
            "replay's summary names the interruption"
        );
    }
}

#[test]
fn kill_9_of_a_dry_run_leaves_no_simulator_running() {
    killed_mid_run_leaves_nothing_running(&[]);
}

#[test]
fn kill_9_of_a_dry_run_on_qemu_leaves_no_qemu_running() {
    let image = common::qemu_image();
    killed_mid_run_leaves_nothing_running(&["--mcu", "qemu", "--qemu-firmware", image.to_str().expect("utf8")]);
}

#[test]
fn a_run_that_ended_or_still_runs_is_not_interrupted() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tetherlab::daemon::rundir::RunDir::create(tmp.path(), "live").expect("run dir");
    dir.write("summary.json", r#"{"status": "running"}"#).expect("write");
    assert_eq!(
        tetherlab::daemon::rundir::interrupted(&dir.path),
        None,
        "its host (this test) holds the lock"
    );
    let path = dir.path.clone();
    drop(dir);
    assert!(
        tetherlab::daemon::rundir::interrupted(&path).is_some(),
        "the lock went with its host"
    );
    std::fs::write(path.join("summary.json"), r#"{"status": "completed"}"#).expect("write");
    assert_eq!(tetherlab::daemon::rundir::interrupted(&path), None);
}
