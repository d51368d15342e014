//! The whole daemon — connect, verify, spin-up, release, transit, observe,
//! stop, the logs and the summary — through the in-process rig on a manual
//! clock: `tetherlab::daemon::execute` with the endpoints a test passes
//! (a `MotionLink` to the firmware core in this process, and its synthetic
//! camera), no pty, no simulator process, and no wall-clock pacing.

use std::path::Path;
use std::time::Instant;

use firmware_core::FirmwareConfig;
use hil_sim::camera::{Camera, CameraOptions};
use hil_sim::inprocess_link::{InProcessCamera, InProcessRig};
use tetherlab::daemon::{execute, Backlog, Endpoints, ResolvedRig, RunDir, RunRequest, RunStatus};
use tetherlab::dynamics::Model;
use tetherlab::profile::{Profile, SampledProfile};

fn repo(p: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(p)
}

#[test]
fn a_whole_run_goes_through_the_in_process_rig_on_a_manual_clock() {
    let tmp = tempfile::tempdir().expect("tmp");
    let text = std::fs::read_to_string(repo("calibration/paper-rig.toml")).expect("paper rig");
    let text = text.replace("observe_orbits = 2.0", "observe_orbits = 0.5").replace(
        "calibration = \"paper-camera.toml\"",
        &format!(
            "calibration = {:?}",
            repo("calibration/paper-camera.toml").display().to_string()
        ),
    );
    let cfg_path = tmp.path().join("rig.toml");
    std::fs::write(&cfg_path, text).expect("write");
    // A constant-speed descent as the reel runs it: smooth ramps that keep the tethers taut.
    let paper = Model::new(&tetherlab::dynamics::ModelParams::preset("rig-paper").expect("preset"));
    let descent =
        tetherlab::check::reel_constant_speed(&paper, tetherlab::profile::Direction::Descent, 3.6).expect("feasible");
    let profile_path = tmp.path().join("descent.csv");
    let file = std::fs::File::create(&profile_path).expect("create");
    tetherlab::profile::write_csv(std::io::BufWriter::new(file), &descent, 201).expect("write");

    let rig = ResolvedRig::load(Some(&cfg_path)).expect("rig");
    let profile = SampledProfile::from_csv_path(&profile_path, rig.l_m()).expect("profile");
    let model = Model::new(&rig.params);
    let sim = InProcessRig::start(FirmwareConfig::paper_rig(), model.clone(), profile.at(0.0).l1_m);
    let (cal, truth, fps) = (rig.calibration.clone(), sim.truth(), rig.config.camera.fps);
    let shaft = (
        tetherlab::link::scale::AxisScale::rotary(rig.config.main_shaft.steps_per_rev),
        f64::from(FirmwareConfig::paper_rig().clock_hz),
    );
    let endpoints = Endpoints {
        link: sim.link(),
        link_name: "in-process MCU".into(),
        camera: Box::new(move || {
            Ok(Box::new(InProcessCamera {
                camera: Camera::new(&cal, CameraOptions::default()),
                model,
                truth,
                shaft,
                fps,
                next: 0,
            }) as _)
        }),
        camera_name: "in-process camera".into(),
        backlog: Backlog::Block,
        frames_show_the_rig: true,
    };
    let req = RunRequest {
        rig,
        profile_path,
        profile,
        name: "in-process".into(),
        dry_run: true,
        simulator: Vec::new(),
        progress: false,
        pace: None,
        closed_loop: None,
        start_timeout: tetherlab::daemon::START_TIMEOUT,
        monitor: None,
    };
    let dir = RunDir::create(&tmp.path().join("runs"), "in-process").expect("run dir");
    let wall = Instant::now();
    let out = execute(&req, &dir, endpoints).expect("the run starts");
    let wall_s = wall.elapsed().as_secs_f64();
    sim.stop();
    let s = &out.summary;
    assert_eq!(s.status, RunStatus::Completed, "{:?}", s.abort);
    let t = s.truth.as_ref().expect("truth against the camera");
    assert!(
        t.rms_filtered_rad.iter().all(|&e| e <= 5e-3),
        "{:?}",
        t.rms_filtered_rad
    );
    assert!(s.reel.max_error_steps.is_some_and(|e| e <= 1.0), "{:?}", s.reel);
    // On a manual clock the release is exactly on its schedule.
    assert_eq!(s.timing.release_error_ms, Some(0.0));
    let rig_s = s.timing.rig_time_s;
    assert!(wall_s < rig_s, "{rig_s} s of rig time took {wall_s} s");
    let rec = sim.record();
    assert!(rec.steps[0].len() > 10_000, "{} reel steps", rec.steps[0].len());
    for f in [
        "telemetry.csv",
        "tracking.csv",
        "truth.csv",
        "events.jsonl",
        "summary.json",
    ] {
        assert!(dir.file(f).is_file(), "no {f}");
    }
    eprintln!("in-process run: {rig_s:.1} s of rig time in {wall_s:.2} s of wall time");
}
