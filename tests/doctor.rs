//! `tetherlab doctor` as an operator runs it before the first run: against
//! `tetherlab-sim` on its pty and against the firmware image in QEMU.

mod common;

use std::path::{Path, PathBuf};

use common::tetherlab;
use tetherlab::sim_child::SimChild;
use tetherlab::sim_options::SimOptions;

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// `tetherlab-sim` beside the tetherlab binary, with its defaults; killed on drop.
fn start_sim() -> SimChild {
    let bin = Path::new(env!("CARGO_BIN_EXE_tetherlab")).with_file_name("tetherlab-sim");
    SimChild::start(&bin, &SimOptions::default(), None)
        .unwrap_or_else(|e| panic!("{e:#}: run the tests with `cargo test --workspace --release`"))
}

fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn doctor_describes_the_simulated_rig_toggles_the_clamp_and_jogs() {
    let sim = start_sim();
    let o = tetherlab(&[
        "doctor",
        "--port",
        sim.device.to_str().expect("utf-8"),
        "--jog",
        "reel:+100",
        "--jog",
        "shaft:-40",
    ]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    for want in [
        "protocol 2",
        "1000000 Hz declared",
        "axis reel: 40000 steps/unit, up to 20000 steps/s",
        "axis slider: not fitted",
        "config: ok `reel.steps_per_m` = 40000",
        "clamp: released +0.000 ms from schedule, held +0.000 ms",
        "inputs: e-stop released",
        "jog Reel +100 steps: from 0 to 100",
        "jog MainShaft -40 steps: from 0 to -40",
        "every check passed",
    ] {
        assert!(out.contains(want), "no `{want}` in\n{out}");
    }
}

#[test]
fn doctor_names_a_config_that_disagrees_with_the_controller() {
    let sim = start_sim();
    let tmp = tempfile::tempdir().expect("tmp");
    let text = std::fs::read_to_string(repo("calibration/paper-rig.toml")).expect("paper rig");
    let cal = repo("calibration/paper-camera.toml");
    let text = text.replace("steps_per_m = 40000.0", "steps_per_m = 20000.0").replace(
        "calibration = \"paper-camera.toml\"",
        &format!("calibration = {:?}", cal.display().to_string()),
    );
    let cfg = tmp.path().join("rig.toml");
    std::fs::write(&cfg, text).expect("write");
    let o = tetherlab(&[
        "doctor",
        "--port",
        sim.device.to_str().expect("utf-8"),
        "--config",
        cfg.to_str().expect("utf8"),
    ]);
    assert!(!o.status.success());
    let out = stdout(&o);
    assert!(
        out.contains("config: FAIL `reel.steps_per_m` = 20000, the controller has 40000"),
        "{out}"
    );
    let bad = tetherlab(&[
        "doctor",
        "--port",
        sim.device.to_str().expect("utf-8"),
        "--jog",
        "elevator:5",
    ]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown axis `elevator`"));
}

#[test]
fn doctor_describes_the_firmware_in_qemu() {
    let image = common::qemu_image();
    let tmp = tempfile::tempdir().expect("tmp");
    let qemu = tetherlab::qemu::QemuMcu::start(&image, &tmp.path().join("qemu.log")).expect("QEMU boots");
    let port = qemu.device.display().to_string();
    let o = tetherlab(&["doctor", "--port", &port, "--jog", "reel:+25"]);
    let out = stdout(&o);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    for want in [
        "25000000 Hz declared",
        "state at connect: shut down (Reset)",
        "jog Reel +25 steps: from 0 to 25",
    ] {
        assert!(out.contains(want), "no `{want}` in\n{out}");
    }
    // A second doctor against the same, still running, QEMU: the host restarts, the MCU does not.
    let again = tetherlab(&["doctor", "--port", &port]);
    assert!(again.status.success(), "{}", stdout(&again));
    assert!(
        !stdout(&again).contains("state at connect: shut down (Reset)"),
        "{}",
        stdout(&again)
    );
}
