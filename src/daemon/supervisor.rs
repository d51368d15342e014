//! The supervisor: walks the experiment's states, owns the channels, reacts
//! to Ctrl-C (controlled stop) and faults (emergency stop), and closes
//! everything whatever happens.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::clock::Clock;

use anyhow::Context;
use tokio::sync::{mpsc, oneshot, watch};
use tracing::{error, info, warn};

use super::capture::{self, CaptureReport, CaptureRow, Opener, Shared};
use super::display::{self, Status};
use super::events::EventsFile;
use super::experiment::{verify, write_commanded, write_run_toml, RunMeta};
use super::rundir::{logger, LogMsg, Logged, RunDir};
use super::summary::{self, Summary};
use super::tasks::{estimate, event_handler, timing};
use super::{CameraEndpoint, RunRequest};
use crate::dynamics::Model;
use crate::link::serial::SerialLink;
use crate::link::session::{Phase, Rig, StreamEnd, StreamReport, StreamStats};
use crate::link::LinkError;
use crate::profile::Profile;
use crate::rig_config::CameraDevice;
use crate::vision::live::LiveCamera;
use crate::vision::replay::ReplayOptions;
use crate::vision::socket::SocketCamera;

/// Logger channel capacity: minutes of telemetry and frames.
const LOG_CAPACITY: usize = 1 << 16;

pub(super) async fn run(req: &RunRequest, dir: &RunDir) -> anyhow::Result<Summary> {
    let _events = EventsFile::start(&dir.file("events.jsonl"))?;
    let mut summary = Summary {
        status: "running".into(),
        kind: if req.dry_run { "dry-run" } else { "run" }.into(),
        ..Summary::default()
    };
    write_summary(dir, &summary)?;
    dir.write("calibration.toml", &req.rig.calibration_text)?;
    info!(dir = %dir.path.display(), rig = %req.rig.origin, profile = %req.profile_path.display(), "run starts");

    let clock = req.clock.clone();
    let shared = Arc::new(Shared::new());
    let (stop_tx, stop_rx) = watch::channel(false);
    spawn_signal_handler(stop_tx, shared.clone());
    let (log_tx, log_rx) = mpsc::channel::<LogMsg>(LOG_CAPACITY);
    let (live_tx, live_rx) = mpsc::channel::<CaptureRow>(64);
    let (ready_tx, ready_rx) = oneshot::channel();
    let (status_tx, status_rx) = watch::channel(Status::default());
    let view = tokio::spawn(display::show(status_rx, req.progress));

    phase(&status_tx, Phase::Connect, None);
    let cal = req.rig.calibration.clone();
    let capture = capture::spawn(
        opener(&req.camera, &req.rig, clock.clone()),
        cal.clone(),
        req.rig.l_m(),
        req.rig.config.camera.fps,
        &dir.path,
        shared.clone(),
        log_tx.clone(),
        live_tx,
        ready_tx,
    )?;
    let log_dir = dir.clone();
    let dry = req.dry_run;
    let logger = tokio::task::spawn_blocking(move || logger(&log_dir, log_rx, dry));

    let started = before_motion(req, dir, ready_rx, &stop_rx).await;
    let (mut rig, plan, l0, spm) = match started {
        Ok(v) => v,
        Err(e) => {
            error!(error = %format!("{e:#}"), "run refused before any motion");
            shared.stop.store(true, Ordering::SeqCst);
            drop(log_tx);
            let _ = close_workers(capture, logger, Duration::from_secs(5)).await;
            summary.status = "aborted".into();
            summary.reason = Some(format!("{e:#}"));
            write_summary(dir, &summary)?;
            drop(status_tx);
            let _ = view.await;
            return Err(e);
        }
    };

    // 4..8: spin-up, release, transit, observe, stop, in the streamer task.
    let estimator = tokio::spawn(estimate(live_rx, status_tx.clone(), rig.clock()));
    let cfg = req.rig.stream_config();
    // The experiment on the rig's clock, spin-up to rest (even if it ends early).
    let rig_s = plan.motion.duration_s();
    let (estop_tx, estop_rx) = oneshot::channel::<String>();
    let spr = f64::from(rig.info.axes[1].steps_per_unit);
    let mut on_event = event_handler(
        shared.clone(),
        log_tx.clone(),
        status_tx.clone(),
        l0,
        spm,
        spr,
        clock.clone(),
    );
    drop(log_tx);
    let wall_start = Instant::now();
    let streamer = tokio::spawn(async move {
        let result = tokio::select! {
            r = rig.stream_planned(plan, &cfg, stop_rx, &mut on_event) => r,
            reason = estop_rx => Err(LinkError::Fault(reason.unwrap_or_else(|_| "supervisor gone".into()))),
        };
        if let Err(e) = &result {
            error!(error = %e, "emergency stop");
            if tokio::time::timeout(Duration::from_secs(1), rig.emergency_stop())
                .await
                .is_err()
            {
                warn!("the emergency stop could not be sent: the controller's watchdog stops the motors");
            }
        }
        (rig, result)
    });
    // The rig (and its link's heartbeats) lives until everything is recorded.
    let (rig, result) = supervise(streamer, estop_tx, &shared).await?;
    let mcu_end = rig.mcu_now();

    let (status, reason, stats) = match result {
        Ok((_, StreamEnd::Completed, s)) => ("completed", None, s),
        Ok((_, StreamEnd::Stopped, s)) => (
            "aborted",
            Some("stopped by the operator (Ctrl-C): reel halted, table ramped down".to_string()),
            s,
        ),
        Err(e) => ("aborted", Some(e.to_string()), StreamStats::default()),
    };
    let fault = shared.fault.lock().ok().and_then(|f| f.clone());
    let reason = reason.or(fault.clone().filter(|_| status == "aborted"));
    phase(
        &status_tx,
        if status == "completed" {
            Phase::Finished
        } else {
            Phase::Aborted
        },
        None,
    );
    if status == "aborted" {
        // Record up to now only.
        let tb = shared.run_clock.lock().ok().and_then(|g| *g);
        if let Some(tb) = tb {
            shared.set_until(tb.run_s_of_mcu(mcu_end));
        } else {
            shared.stop.store(true, Ordering::SeqCst);
        }
        warn!(reason = reason.as_deref().unwrap_or(""), "run aborted");
    }
    let (cap_report, logged) = match close_workers(capture, logger, Duration::from_secs(120)).await {
        Ok(v) => v,
        Err(e) => {
            // The files are as complete as the workers left them; say so and stop here.
            error!(error = %format!("{e:#}"), "closing the capture and the logger failed");
            summary.status = "aborted".into();
            summary.reason = Some(reason.map_or(format!("{e:#}"), |r| format!("{r}; then {e:#}")));
            write_summary(dir, &summary)?;
            return Ok(summary);
        }
    };
    // Spin-up to the last frame recorded and logged.
    let wall_s = wall_start.elapsed().as_secs_f64();
    let latency = estimator.await.unwrap_or_default();
    let clock_hz = f64::from(rig.info.clock_hz);
    drop(rig);
    drop(status_tx);
    let _ = view.await;

    summary.status = status.into();
    summary.reason = reason;
    summary.timing = timing(rig_s, &stats, wall_s, &latency, clock_hz);
    let model = Model::new(&req.rig.params);
    let inputs = summary::Inputs {
        dir,
        cal: &cal,
        filter: ReplayOptions {
            cutoff_hz: req.rig.config.filter.cutoff_hz,
            order: req.rig.config.filter.order,
            tether_m: Some(req.rig.l_m()),
        },
        model: &model,
        profile: &req.profile,
        steps_per_m: spm,
        observe_s: req.rig.observe_s(),
        logged: &logged,
        capture: &cap_report,
    };
    if let Err(e) = summary::finish(&inputs, &mut summary) {
        warn!(error = %format!("{e:#}"), "the summary is incomplete");
        summary.reason.get_or_insert(format!("summary incomplete: {e:#}"));
    }
    write_summary(dir, &summary)?;
    info!(status = %summary.status, "run ends");
    Ok(summary)
}

/// States 1-3: connect, verify, slider. Nothing moves here. Returns the
/// checked step plan (streamed as it is), L1 at reel position 0 and the reel's steps per metre.
async fn before_motion(
    req: &RunRequest,
    dir: &RunDir,
    camera_ready: oneshot::Receiver<anyhow::Result<()>>,
    stop: &watch::Receiver<bool>,
) -> anyhow::Result<(Rig<SerialLink>, StreamReport, f64, f64)> {
    let link = SerialLink::open_with(&req.port, req.rig.config.serial.baud, req.clock.clone())?;
    let rig = Rig::connect_with(link, req.pace.clone())
        .await
        .with_context(|| format!("no handshake with the motion controller on {}", req.port.display()))?;
    info!(
        clock_hz = rig.info.clock_hz,
        firmware = rig.info.firmware_version,
        "motion controller connected"
    );
    tokio::time::timeout(Duration::from_secs(10), camera_ready)
        .await
        .context("the camera gave no frame within 10 s")?
        .context("the camera thread ended")??;
    info!(camera = %camera_name(&req.camera), "camera streaming");
    info!(phase = "verify", "checking the profile and the limits");
    verify(&req.rig, &rig.info, &req.profile_path, &req.profile)?;
    let cfg = req.rig.stream_config();
    let plan = rig.plan(&req.profile, &cfg, 0)?;
    let spm = f64::from(rig.info.axes[0].steps_per_unit);
    write_run_toml(
        dir,
        RunMeta {
            name: &req.name,
            kind: if req.dry_run { "dry-run" } else { "run" },
            port: &req.port,
            camera: &camera_name(&req.camera),
            simulator: req.simulator.clone(),
        },
        &req.rig,
        &rig.info,
        &req.profile_path,
        &req.profile,
    )?;
    write_commanded(dir, &req.profile, &cfg, spm)?;
    let l0 = req.profile.at(0.0).l1_m;
    info!(
        l1_start_m = l0,
        "reel position 0 is L1 at the profile's start: the climber must be placed there"
    );
    if req.rig.config.slider.enabled {
        anyhow::bail!(
            "{}: `slider.enabled` = true: expected false (this release does not drive the slider; set R by hand)",
            req.rig.origin
        );
    }
    info!(phase = "slider", "skipped: slider.enabled = false, R stays where it is");
    anyhow::ensure!(!*stop.borrow(), "stopped by the operator (Ctrl-C) before any motion");
    Ok((rig, plan, l0, spm))
}

type StreamResult = Result<(StreamReport, StreamEnd, StreamStats), LinkError>;

/// Waits for the streamer; raises an emergency stop on the first fault.
async fn supervise(
    mut streamer: tokio::task::JoinHandle<(Rig<SerialLink>, StreamResult)>,
    estop: oneshot::Sender<String>,
    shared: &Shared,
) -> anyhow::Result<(Rig<SerialLink>, StreamResult)> {
    let mut estop = Some(estop);
    let mut tick = tokio::time::interval(Duration::from_millis(20));
    loop {
        tokio::select! {
            r = &mut streamer => return r.context("the streamer task failed"),
            _ = tick.tick() => {
                let fault = shared.fault.lock().ok().and_then(|f| f.clone());
                if let Some(f) = fault {
                    if let Some(tx) = estop.take() {
                        error!(fault = %f, "fault: emergency stop");
                        let _ = tx.send(f);
                    }
                }
            }
        }
    }
}

/// Ctrl-C: the first is a controlled stop, a second one an emergency stop.
fn spawn_signal_handler(stop: watch::Sender<bool>, shared: Arc<Shared>) {
    tokio::spawn(async move {
        while tokio::signal::ctrl_c().await.is_ok() {
            if *stop.borrow() {
                shared.raise("a second Ctrl-C".into());
            } else {
                warn!("Ctrl-C: controlled stop (reel halts, table ramps down); Ctrl-C again for an emergency stop");
                let _ = stop.send(true);
            }
        }
    });
}

async fn close_workers(
    capture: std::thread::JoinHandle<CaptureReport>,
    logger: tokio::task::JoinHandle<anyhow::Result<Logged>>,
    wait: Duration,
) -> anyhow::Result<(CaptureReport, Logged)> {
    let cap = tokio::task::spawn_blocking(move || capture.join());
    let cap = match tokio::time::timeout(wait, cap).await {
        Ok(Ok(Ok(r))) => r,
        Ok(_) => anyhow::bail!("the capture thread panicked"),
        Err(_) => anyhow::bail!("the capture thread did not finish within {wait:?}"),
    };
    let logged = logger.await.context("the logger panicked")??;
    Ok((cap, logged))
}

pub(super) fn phase(status: &watch::Sender<Status>, p: Phase, t_s: Option<f64>) {
    info!(phase = ?p, t_s, "state");
    status.send_modify(|s| s.phase = p);
}

fn write_summary(dir: &RunDir, s: &Summary) -> anyhow::Result<()> {
    dir.replace("summary.json", &serde_json::to_string_pretty(s)?)
}

fn camera_name(c: &CameraEndpoint) -> String {
    match c {
        CameraEndpoint::Device(CameraDevice::Index(i)) => format!("index {i}"),
        CameraEndpoint::Device(CameraDevice::Path(p)) => p.clone(),
        CameraEndpoint::Socket(p) => format!("unix:{}", p.display()),
    }
}

fn opener(c: &CameraEndpoint, rig: &super::ResolvedRig, clock: Clock) -> Opener {
    let cam = rig.config.camera.clone();
    match c.clone() {
        CameraEndpoint::Socket(p) => {
            Box::new(move || Ok(Box::new(SocketCamera::connect(&p, Duration::from_secs(10))?) as _))
        }
        CameraEndpoint::Device(d) => Box::new(move || {
            let dev = match &d {
                CameraDevice::Index(i) => Ok(*i),
                CameraDevice::Path(p) => Err(p.as_str()),
            };
            Ok(Box::new(LiveCamera::open(dev, cam.width_px, cam.height_px, cam.fps, clock)?) as _)
        }),
    }
}
