//! The protocol conformance suite against (a) the firmware core in-process
//! on a manual clock and (b) `tetherlab-sim` over its pty. One line per
//! check is printed (`--nocapture` shows them).

use std::path::Path;
use std::process::{Command, Stdio};

use firmware_core::FirmwareConfig;
use hil_sim::inprocess::InProcess;
use tetherlab::conformance::{self, pty, pty::SerialTransport, Outcome};
use tetherlab::sim_child::SimChild;
use tetherlab::sim_options::SimOptions;

/// The targets behind a pty measure host-time intervals: one at a time, with
/// no CPU-bound in-process run beside them.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn assert_all_pass(target: &str, results: &[conformance::CheckResult]) {
    let failed: Vec<String> = results
        .iter()
        .filter_map(|r| match &r.outcome {
            Outcome::Fail(d) => Some(format!("{}: {d}", r.name)),
            Outcome::Pass(_) => None,
        })
        .collect();
    assert!(failed.is_empty(), "{target}: {failed:#?}");
    let expected = if target == "in-process" {
        conformance::check_names().len()
    } else {
        conformance::quick_check_names().len()
    };
    assert_eq!(results.len(), expected, "every check ran");
}

#[test]
fn the_core_in_process_conforms() {
    let _one = serial();
    let mut t = InProcess::boot(FirmwareConfig::paper_rig());
    let results = conformance::run(&mut t, &[]);
    assert_all_pass("in-process", &results);
    assert_eq!(t.stats().rx_overruns, 0, "the suite honours the window");
}

#[test]
fn the_core_advertising_a_window_of_2_conforms() {
    let _one = serial();
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.receive_window = 2;
    let mut t = InProcess::boot(cfg);
    let results = conformance::run(&mut t, &["handshake", "window", "stepping", "host-restart"]);
    assert!(
        results.iter().all(|r| matches!(r.outcome, Outcome::Pass(_))),
        "{results:#?}"
    );
    assert_eq!(t.stats().rx_overruns, 0);
}

#[test]
fn tetherlab_sim_over_its_pty_conforms() {
    let _one = serial();
    let sim = SimChild::start(
        Path::new(env!("CARGO_BIN_EXE_tetherlab-sim")),
        &SimOptions::default(),
        None,
    )
    .expect("tetherlab-sim starts");
    let mut t = SerialTransport::open(&sim.device, 250_000).expect("open the pty");
    let results = conformance::run(&mut t, &conformance::quick_check_names());
    assert_all_pass("tetherlab-sim", &results);
}

/// Builds the QEMU board image (`scripts/build-qemu-firmware`) and returns its path.
fn qemu_image() -> std::path::PathBuf {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let status = Command::new(repo.join("scripts/build-qemu-firmware"))
        .stdout(Stdio::null())
        .status()
        .expect("scripts/build-qemu-firmware runs");
    assert!(
        status.success(),
        "building the QEMU image failed: run scripts/setup first"
    );
    repo.join(tetherlab::qemu::DEFAULT_IMAGE)
}

#[test]
fn the_firmware_in_qemu_conforms_and_a_second_host_connects_without_a_reboot() {
    let _one = serial();
    let tmp = tempfile::tempdir().expect("tmp");
    let qemu = tetherlab::qemu::QemuMcu::start(&qemu_image(), &tmp.path().join("qemu.log")).expect("QEMU boots");
    {
        let mut t = SerialTransport::open(&qemu.device, 250_000)
            .expect("open UART0's pty")
            .with_jitter_s(pty::QEMU_JITTER_S);
        let results = conformance::run(&mut t, &conformance::quick_check_names());
        assert_all_pass("QEMU", &results);
    }
    // A new host process's transport on the same, still running, QEMU.
    let mut t = SerialTransport::open(&qemu.device, 250_000)
        .expect("reopen")
        .with_jitter_s(pty::QEMU_JITTER_S);
    let again = conformance::run(&mut t, &["handshake", "stepping", "host-restart"]);
    assert!(
        again.iter().all(|r| matches!(r.outcome, Outcome::Pass(_))),
        "{again:#?}"
    );
}
