//! Issue 21, section 5: every way out of a run writes its summary, with the
//! reason. Each of a run's endpoints is made to fail as it starts (the
//! simulator exits, or prints no pty in time; QEMU exits without its ptys;
//! the pty is no serial device; the camera socket never appears; the
//! hardware's port does not exist), and each run leaves `run.toml`,
//! `profile.csv`, `calibration.toml` and a `summary.json` saying why, an exit
//! code of 1 and the directory named on stderr.
//!
//! The failing parts are small shell scripts standing in for the simulator
//! or QEMU, or wrapping the real simulator; everything else is real.

mod common;

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// An executable shell script `name` in `dir`.
fn script(dir: &Path, name: &str, body: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, format!("#!/bin/bash\n{body}\n")).expect("write script");
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    p
}

/// `tetherlab` with `args` and `env`, its runs in `dir/runs`.
fn tetherlab(dir: &Path, args: &[&str], env: &[(&str, String)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    cmd.args(args)
        .args(["--runs-dir", dir.join("runs").to_str().expect("utf-8")]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.env("RUST_BACKTRACE", "0").output().expect("tetherlab runs")
}

/// A dry-run of a short descent with `more` options.
fn dry_run(dir: &Path, more: &[&str], env: &[(&str, String)]) -> Output {
    let profile = common::descent(dir, 3.6);
    let mut args = vec!["dry-run", "--profile", profile.to_str().expect("utf-8")];
    args.extend_from_slice(more);
    tetherlab(dir, &args, env)
}

/// The one run directory under `dir/runs`, after a run that failed: its
/// summary, with the checks every such run must pass.
fn failed_run(dir: &Path, out: &Output) -> (PathBuf, Value) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let runs: Vec<_> = std::fs::read_dir(dir.join("runs"))
        .expect("runs dir")
        .map(|e| e.expect("entry").path())
        .collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let run = runs[0].clone();
    assert!(
        stderr.contains(&format!("run directory: {}", run.display())),
        "the error names the run directory:\n{stderr}"
    );
    for f in ["run.toml", "profile.csv", "calibration.toml", "summary.json"] {
        assert!(run.join(f).is_file(), "{f} missing in {}", run.display());
    }
    let s = common::summary(&run);
    assert_eq!(s["status"], "aborted", "{s}");
    assert!(
        tetherlab::daemon::rundir::interrupted(&run).is_none(),
        "a run that ended is not interrupted"
    );
    (run, s)
}

/// The reason's kind and words.
fn reason(s: &Value) -> (&str, &str) {
    (
        s["abort"]["kind"].as_str().expect("abort.kind"),
        s["reason"].as_str().expect("reason"),
    )
}

/// `run.toml` names the controller's firmware only if it answered.
fn identified(run: &Path) -> bool {
    let t: toml::Value = std::fs::read_to_string(run.join("run.toml"))
        .expect("run.toml")
        .parse()
        .expect("run.toml parses");
    t["run"].get("firmware_version").is_some()
}

#[test]
fn a_simulator_that_exits_before_its_pty_leaves_a_summary_with_its_log() {
    let tmp = tempfile::tempdir().expect("tmp");
    let sim = script(
        tmp.path(),
        "sim",
        "echo 'tetherlab-sim: cannot open a pseudo-terminal (test)' >&2; exit 3",
    );
    let out = dry_run(tmp.path(), &["--fast"], &[("TETHERLAB_SIM", sim.display().to_string())]);
    let (run, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "start_up");
    assert!(
        words.contains("exited before printing its pty (exit status: 3)")
            && words.contains("cannot open a pseudo-terminal (test)"),
        "{words}"
    );
    assert!(!identified(&run));
}

#[test]
fn a_simulator_that_prints_no_pty_in_time_leaves_a_summary_naming_the_time_out() {
    let tmp = tempfile::tempdir().expect("tmp");
    let sim = script(tmp.path(), "sim", "exec sleep 60");
    let out = dry_run(
        tmp.path(),
        &["--fast", "--start-timeout-s", "1"],
        &[("TETHERLAB_SIM", sim.display().to_string())],
    );
    let (_, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "start_up");
    assert!(
        words.contains("printed no pty within 1 s") && words.contains("sim.log is empty"),
        "{words}"
    );
}

#[test]
fn a_pty_that_is_no_serial_device_leaves_a_summary() {
    let tmp = tempfile::tempdir().expect("tmp");
    let sim = script(tmp.path(), "sim", "echo /dev/null; exec sleep 60");
    let out = dry_run(tmp.path(), &["--fast"], &[("TETHERLAB_SIM", sim.display().to_string())]);
    let (_, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "start_up");
    assert!(words.contains("/dev/null is not a serial device"), "{words}");
}

#[test]
fn a_qemu_that_exits_without_its_ptys_leaves_a_summary_and_its_log() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bin = tmp.path().join("bin");
    std::fs::create_dir(&bin).expect("bin");
    script(
        &bin,
        "qemu-system-arm",
        "echo 'qemu-system-arm: cannot load the kernel (test)' >&2; exit 1",
    );
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    // Any file will do as the image: the stand-in never reads it.
    let image = tmp.path().join("firmware.elf");
    std::fs::write(&image, b"not an image").expect("image");
    let out = dry_run(
        tmp.path(),
        &["--mcu", "qemu", "--qemu-firmware", image.to_str().expect("utf-8")],
        &[("PATH", path)],
    );
    let (run, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "start_up");
    assert!(
        words.contains("QEMU exited after naming 0 of its two serial ptys"),
        "{words}"
    );
    let log = std::fs::read_to_string(run.join("qemu.log")).expect("qemu.log");
    assert!(log.contains("cannot load the kernel (test)"), "{log}");
}

#[test]
fn a_camera_socket_that_never_connects_leaves_a_summary_after_the_handshake() {
    let tmp = tempfile::tempdir().expect("tmp");
    let real = Path::new(env!("CARGO_BIN_EXE_tetherlab")).with_file_name("tetherlab-sim");
    assert!(real.is_file(), "tetherlab-sim beside tetherlab: {}", real.display());
    // The real simulator, its camera served on a socket nobody connects to.
    let sim = script(
        tmp.path(),
        "sim",
        &format!(
            r#"args=()
while [ $# -gt 0 ]; do
  if [ "$1" = --camera-socket ]; then args+=("$1" "$2.elsewhere"); shift 2; else args+=("$1"); shift; fi
done
exec {} "${{args[@]}}""#,
            real.display()
        ),
    );
    let out = dry_run(
        tmp.path(),
        &["--fast", "--start-timeout-s", "1"],
        &[("TETHERLAB_SIM", sim.display().to_string())],
    );
    let (run, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "before_motion");
    assert!(words.contains("no frame stream within 1 s"), "{words}");
    // The controller answered before the camera was given up on.
    assert!(identified(&run));
}

#[test]
fn a_hardware_port_that_does_not_exist_leaves_a_summary() {
    let tmp = tempfile::tempdir().expect("tmp");
    let profile = common::descent(tmp.path(), 3.6);
    let config = common::short_config(tmp.path(), 0.5);
    let out = tetherlab(
        tmp.path(),
        &[
            "run",
            "--config",
            config.to_str().expect("utf-8"),
            "--profile",
            profile.to_str().expect("utf-8"),
            "--port",
            "/dev/ttyTETHERLAB-NONE",
        ],
        &[],
    );
    let (run, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "start_up");
    assert!(words.contains("cannot open /dev/ttyTETHERLAB-NONE"), "{words}");
    let toml = std::fs::read_to_string(run.join("run.toml")).expect("run.toml");
    assert!(toml.contains("serial_port = \"/dev/ttyTETHERLAB-NONE\""), "{toml}");
}

#[test]
fn a_controller_that_never_answers_the_handshake_leaves_a_summary() {
    let tmp = tempfile::tempdir().expect("tmp");
    // The real simulator, dropping every frame from the host.
    let out = dry_run(tmp.path(), &["--sim-drop-rate", "1"], &[]);
    let (run, s) = failed_run(tmp.path(), &out);
    let (kind, words) = reason(&s);
    assert_eq!(kind, "before_motion");
    assert!(
        words.contains("no handshake with the motion controller")
            && words.contains("timed out waiting for the MCU's answer to a link reset"),
        "{words}"
    );
    assert!(!identified(&run));
}
