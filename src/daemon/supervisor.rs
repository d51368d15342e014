//! The supervisor: walks the experiment's states, owns the channels, reacts
//! to Ctrl-C (controlled stop) and faults (emergency stop), and closes
//! everything whatever happens. It is generic over its endpoints: any
//! [`MotionLink`] and any camera opener, passed in by the CLI (`run` and
//! `dry-run` differ only in which) or by a test.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use firmware_protocol::message::{Axis, Direction, HostMessage};
use tokio::sync::{mpsc, oneshot, watch};
use tracing::{error, info, warn};

use super::capture::{CaptureReport, CaptureRow, CaptureTask, Shared};
use super::closed_loop::ClosedLoop;
use super::display::phase;
use super::display::{self, Status};
use super::events::EventsFile;
use super::experiment::{record_request, verify, write_commanded};
use super::handler::{event_handler, timing};
use super::motion_record::Recorded;
use super::outcome::{AbortReason, PlacementFailed, Refused, StopSource};
use super::rundir::{LogMsg, Logged, RunDir};
use super::summary::{self, Summary};
use super::task::{EstimatorTask, LoggerTask, Running};
use super::{Endpoints, RunRequest};
use crate::clock::Stopwatch;
use crate::dynamics::Model;
use crate::link::scale::{AxisScale, RigScale};
use crate::link::session::Phase;
use crate::link::session::{Rig, StreamEnd, StreamReport, StreamStats};
use crate::link::MotionLink;
use crate::profile::Profile;
use crate::vision::replay::ReplayOptions;

/// Logger channel capacity: minutes of telemetry and frames.
const LOG_CAPACITY: usize = 1 << 16;

/// What is ready before anything moves: the connected rig, its checked plan
/// (placed on the MCU clock when streamed), the reel's origin and scale, and
/// the closed loop when asked for (its re-plans wired to the stream).
struct Prepared<L> {
    rig: Rig<L>,
    plan: StreamReport,
    /// The axes' scales, the reel's origin from the placement.
    scale: RigScale,
    closed: Option<ClosedLoop>,
}

/// The run's workers: the capture thread and the logger (both own their
/// channels' receiving ends), and the operator view.
struct Workers {
    capture: Running<CaptureReport>,
    logger: Running<anyhow::Result<Logged>>,
    view: tokio::task::JoinHandle<()>,
    status: watch::Sender<Status>,
}

impl Workers {
    /// Starts the view (in phase Connect), the capture thread and the logger.
    fn start(
        req: &RunRequest,
        dir: &RunDir,
        capture: CaptureTask,
        ready: oneshot::Sender<anyhow::Result<()>>,
        log_rx: mpsc::Receiver<LogMsg>,
        health: Option<Arc<crate::link::health::LinkHealth>>,
    ) -> anyhow::Result<Self> {
        let (status, status_rx) = watch::channel(Status::default());
        if let Some(hub) = &req.monitor {
            tokio::spawn(super::feed::status(status_rx.clone(), hub.clone(), health));
            let (profile, params, observe_s) = (req.profile.clone(), req.rig.params.clone(), req.rig.observe_s());
            let hub = hub.clone();
            std::thread::spawn(move || super::feed::plan(&profile, &params, observe_s, &hub));
        }
        let view = tokio::spawn(display::show(status_rx, req.progress));
        phase(&status, Phase::Connect, None);
        let capture = Running::Thread(capture.spawn(ready)?);
        let logger = LoggerTask {
            dir: dir.clone(),
            rx: log_rx,
            truth: req.dry_run,
        }
        .spawn();
        Ok(Self {
            capture,
            logger,
            view,
            status,
        })
    }
}

/// How the motion went.
struct Motion<L> {
    rig: Rig<L>,
    abort: Option<AbortReason>,
    stats: StreamStats,
    /// Spin-up to the end of the stream, wall time [s].
    wall_s: f64,
}

/// Runs the experiment; `summary` is the caller's, so that whatever way this
/// ends, the caller can write it (see [`super::execute`]).
pub(super) async fn run<L: MotionLink + Send + 'static>(
    req: &RunRequest,
    dir: &RunDir,
    ep: Endpoints<L>,
    summary: &mut Summary,
) -> anyhow::Result<()> {
    let _events = EventsFile::start(&dir.file("events.jsonl"), req.monitor.clone())?;
    dir.write("calibration.toml", &req.rig.calibration_text)?;
    let names = (ep.link_name.as_str(), ep.camera_name.as_str());
    record_request(req, dir, names, None)?;
    info!(dir = %dir.path.display(), rig = %req.rig.origin, profile = %req.profile_path.display(), "run starts");

    let shared = Arc::new(Shared::new());
    let (stop_tx, stop_rx) = watch::channel(false);
    spawn_signal_handler(stop_tx, shared.clone(), req.monitor.clone());
    let (log_tx, log_rx) = mpsc::channel::<LogMsg>(LOG_CAPACITY);
    let (live_tx, live_rx) = mpsc::channel::<CaptureRow>(64);
    let (ready_tx, ready_rx) = oneshot::channel();
    let capture = CaptureTask {
        open: ep.camera,
        backlog: ep.backlog,
        shaft_from_telemetry: ep.frames_show_the_rig,
        cal: req.rig.calibration.clone(),
        tether_m: req.rig.l_m(),
        fps: req.rig.config.camera.fps,
        dir: dir.path.clone(),
        shared: shared.clone(),
        log: log_tx.clone(),
        live: live_tx,
        monitor: req.monitor.clone().map(|hub| super::feed::FrameFeed {
            hub,
            clock: ep.link.clock(),
        }),
    };
    let health = ep.link.health();
    let workers = Workers::start(req, dir, capture, ready_tx, log_rx, health)?;

    // Every motion command and report into motion.csv, below the session.
    let link = Recorded::new(ep.link, log_tx.clone(), shared.clone());
    let prepared = match before_motion(req, dir, link, names, ready_rx, &stop_rx, &workers.status).await {
        Ok(p) => p,
        Err(e) => {
            refuse(summary, &e);
            shared.stop.store(true, Ordering::SeqCst);
            drop(log_tx);
            let _ = close_workers(workers.capture, workers.logger, Duration::from_secs(5)).await;
            summary.write(dir)?;
            drop(workers.status);
            let _ = workers.view.await;
            return Err(e);
        }
    };
    let reel = prepared.scale.reel;
    let rig_s = prepared.plan.motion.duration_s();
    let tap = prepared.closed.as_ref().map(ClosedLoop::frames);
    let estimator = EstimatorTask {
        rx: live_rx,
        status: workers.status.clone(),
        clock: prepared.rig.clock(),
        closed_loop: tap,
    }
    .spawn();
    let (motion, closed_loop) = stream(req, prepared, stop_rx, log_tx, &workers.status, &shared).await?;
    let done = Done {
        motion,
        closed_loop,
        estimator,
        rig_s,
        reel,
    };
    record(req, dir, summary, done, workers).await
}

/// The motion is over: what [`record`] needs.
struct Done<L> {
    motion: Motion<L>,
    closed_loop: Option<ClosedLoop>,
    estimator: Running<Vec<f64>>,
    /// The experiment on the rig's clock, spin-up to rest [s].
    rig_s: f64,
    /// The reel's scale, its origin from the placement.
    reel: AxisScale,
}

/// Closes the workers, then writes the summary: the one place a run that
/// moved writes its final `summary.json`.
async fn record<L: MotionLink>(
    req: &RunRequest,
    dir: &RunDir,
    summary: &mut Summary,
    done: Done<Recorded<L>>,
    workers: Workers,
) -> anyhow::Result<()> {
    let Done {
        mut motion,
        closed_loop,
        estimator,
        rig_s,
        reel,
    } = done;
    let clock_hz = f64::from(motion.rig.info.clock_hz);
    summary.end(motion.abort.clone());
    let status = summary.status;
    let Workers {
        capture,
        logger,
        view,
        status: status_tx,
    } = workers;
    // The motion is over: its record's sender goes, so the logger can end.
    motion.rig.link_mut().close_record();
    let (cap_report, logged) = match close_workers(capture, logger, Duration::from_secs(120)).await {
        Ok(v) => v,
        Err(e) => {
            // The files are as complete as the workers left them; say so and stop here.
            logger_failed(summary, &e);
            return summary.write(dir);
        }
    };
    let latency = estimator
        .stop("live estimator", Duration::from_secs(5))
        .await
        .unwrap_or_default();
    // The loop's thread ends once the estimator (its frames' source) has.
    let executed = closed_loop.and_then(|c| finish_closed_loop(c, summary));
    drop(motion.rig);
    drop(status_tx);
    let _ = view.await;

    summary.timing = timing(rig_s, &motion.stats, motion.wall_s, &latency, clock_hz, status);
    analyse(req, dir, summary, executed.as_ref(), reel, (&logged, &cap_report));
    summary.write(dir)?;
    info!(status = %summary.status, "run ends");
    Ok(())
}

/// The run's figures against the model and the truth, into `summary`
/// (what is missing is said in its `reason`, never an error).
fn analyse(
    req: &RunRequest,
    dir: &RunDir,
    summary: &mut Summary,
    executed: Option<&crate::closed_loop::Executed>,
    reel: AxisScale,
    (logged, capture): (&Logged, &CaptureReport),
) {
    let model = Model::new(&req.rig.params);
    let commanded = executed.map_or(&req.profile as &dyn Profile, |e| e as &dyn Profile);
    let moved = match super::executed::Executed::read(&dir.file("motion.csv")) {
        Ok(e) => e.reel_profile(0.0, commanded.duration_s(), super::executed::INTEGRATION_KNOTS_S),
        Err(e) => {
            warn!(error = %e, "the executed motion does not replay: the model is fed the commanded profile");
            None
        }
    };
    let inputs = summary::Inputs {
        dir,
        cal: &req.rig.calibration,
        filter: ReplayOptions {
            cutoff_hz: req.rig.config.filter.cutoff_hz,
            order: req.rig.config.filter.order,
            tether_m: Some(req.rig.l_m()),
        },
        model: &model,
        // What the reel was commanded: with the closed loop, the re-plans from their cuts.
        profile: commanded,
        original: executed.map(|_| &req.profile as &dyn Profile),
        executed: moved.as_ref().map(|m| m as &dyn Profile),
        reel,
        observe_s: req.rig.observe_s(),
        logged,
        capture,
    };
    if let Err(e) = summary::finish(&inputs, summary) {
        warn!(error = %format!("{e:#}"), "the summary is incomplete");
        summary.reason.get_or_insert(format!("summary incomplete: {e:#}"));
    }
}

/// A run that ended before anything moved: refused, or its placement failed.
fn refuse(summary: &mut Summary, e: &anyhow::Error) {
    // A context type is found by downcasting (`chain` yields anyhow's wrapper, never it).
    let placing = e.downcast_ref::<PlacementFailed>().is_some();
    let detail = format!("{e:#}");
    if placing {
        error!(error = %detail, "placing the rig failed: the run ends before the table turns");
    } else {
        error!(error = %detail, "run refused before any motion");
    }
    let why = if placing {
        AbortReason::Placement { detail }
    } else {
        AbortReason::BeforeMotion { detail }
    };
    summary.end(Some(why));
}

/// Closing the capture or the logger failed: the run is aborted, its records as far as they got.
fn logger_failed(summary: &mut Summary, e: &anyhow::Error) {
    error!(error = %format!("{e:#}"), "closing the capture and the logger failed");
    let why = AbortReason::Logger {
        detail: format!("closing the capture and the logger failed: {e:#}"),
    };
    summary.end(Some(why));
}

/// The closed loop's records: the executed profile, or `None` (with a warning) if incomplete.
fn finish_closed_loop(closed: ClosedLoop, summary: &mut Summary) -> Option<crate::closed_loop::Executed> {
    match closed.finish() {
        Ok((executed, figures)) => {
            summary.closed_loop = Some(figures);
            Some(executed)
        }
        Err(e) => {
            warn!(error = %format!("{e:#}"), "the closed loop's records are incomplete");
            None
        }
    }
}

/// States 4..8 (spin-up, release, transit, observe, stop) in the streamer
/// task, supervised: a fault raised anywhere is an emergency stop. Returns
/// how the motion ended, with the rig (its link's heartbeats live until
/// everything is recorded) and the closed loop to finish.
async fn stream<L: MotionLink + Send + 'static>(
    req: &RunRequest,
    p: Prepared<L>,
    stop_rx: watch::Receiver<bool>,
    log_tx: mpsc::Sender<LogMsg>,
    status_tx: &watch::Sender<Status>,
    shared: &Arc<Shared>,
) -> anyhow::Result<(Motion<L>, Option<ClosedLoop>)> {
    let Prepared {
        mut rig,
        plan,
        scale,
        closed,
    } = p;
    let cfg = req.rig.stream_config();
    let (estop_tx, estop_rx) = oneshot::channel::<AbortReason>();
    let mut on_event = event_handler(shared.clone(), log_tx, status_tx.clone(), scale, rig.clock());
    let wall_start = Stopwatch::start();
    let streamer = tokio::spawn(async move {
        let result = tokio::select! {
            r = rig.stream_planned(plan, &cfg, stop_rx, &mut on_event) => r.map_err(|e| AbortReason::from_link(&e)),
            reason = estop_rx => Err(reason.unwrap_or(AbortReason::Check { detail: "the supervisor is gone".into() })),
        };
        if let Err(e) = &result {
            error!(reason = %e, "emergency stop");
            if tokio::time::timeout(Duration::from_secs(1), rig.emergency_stop())
                .await
                .is_err()
            {
                warn!("the emergency stop could not be sent: the controller's watchdog stops the motors");
            }
        }
        (rig, result)
    });
    let (rig, result) = supervise(streamer, estop_tx, shared).await?;
    let wall_s = wall_start.elapsed_s();
    let mcu_end = rig.mcu_now();
    let (abort, stats) = match result {
        Ok((_, StreamEnd::Completed, s)) => (None, s),
        Ok((_, StreamEnd::Stopped, s)) => (
            Some(shared.fault().unwrap_or(AbortReason::Operator {
                emergency: false,
                from: shared.stopped_from.get().copied().unwrap_or_default(),
            })),
            s,
        ),
        Err(e) => (Some(e), StreamStats::default()),
    };
    // The core reports its end; an emergency stop ends the stream before it can.
    if !matches!(status_tx.borrow().phase, Phase::Finished | Phase::Aborted) {
        phase(
            status_tx,
            if abort.is_none() {
                Phase::Finished
            } else {
                Phase::Aborted
            },
            None,
        );
    }
    if let Some(why) = &abort {
        // Record up to now only.
        match shared.run_clock.lock().ok().and_then(|g| *g) {
            Some(tb) => shared.set_until(tb.run_s_of_mcu(mcu_end)),
            None => shared.stop.store(true, Ordering::SeqCst),
        }
        if matches!(why, AbortReason::Operator { emergency: false, .. }) {
            warn!(reason = %why, "run stopped");
        } else {
            warn!(reason = %why, "run aborted");
        }
    }
    Ok((
        Motion {
            rig,
            abort,
            stats,
            wall_s,
        },
        closed,
    ))
}

/// States 1-3: connect, verify, slider. Nothing moves here.
async fn before_motion<L: MotionLink>(
    req: &RunRequest,
    dir: &RunDir,
    link: L,
    (link_name, camera_name): (&str, &str),
    camera_ready: oneshot::Receiver<anyhow::Result<()>>,
    stop: &watch::Receiver<bool>,
    status: &watch::Sender<Status>,
) -> anyhow::Result<Prepared<L>> {
    let rig = Rig::connect_with(link, req.pace.clone())
        .await
        .with_context(|| format!("no handshake with the motion controller on {link_name}"))?;
    info!(
        clock_hz = rig.info.clock_hz,
        firmware = rig.info.firmware_version,
        "motion controller connected"
    );
    // The run is recorded before it is judged, the controller's identity
    // as soon as it answered: a refused run keeps its run.toml and its
    // profile beside the summary that says why.
    record_request(req, dir, (link_name, camera_name), Some(&rig.info))?;
    tokio::time::timeout(req.start_timeout, camera_ready)
        .await
        .with_context(|| {
            format!(
                "the camera gave no frame within {:.0} s",
                req.start_timeout.as_secs_f64()
            )
        })?
        .context("the camera thread ended")??;
    info!(camera = camera_name, "camera streaming");
    phase(status, Phase::Verify, None);
    let refused = |e: anyhow::Error| e.context(Refused("refused before any motion".into()));
    verify(&req.rig, &rig.info, &req.profile_path, &req.profile).map_err(refused)?;
    let cfg = req.rig.stream_config();
    let plan = rig.plan(&req.profile, &cfg, 0).map_err(|e| refused(e.into()))?;
    let mut rig = rig;
    let closed = match req.closed_loop {
        Some(loop_cfg) => {
            let (closed, replacements) =
                ClosedLoop::start(&req.rig, &req.profile, loop_cfg, rig.clock(), dir).map_err(refused)?;
            rig.accept_replacements(replacements);
            info!(
                period_s = loop_cfg.replan_period_s,
                lead_s = loop_cfg.cut_lead_s,
                "closed loop: re-planning from the live angles"
            );
            Some(closed)
        }
        None => None,
    };
    phase(status, Phase::Slider, None);
    let l0 = place_or_stop(&mut rig, req, stop).await?;
    let scale = RigScale::new(&rig.info.axes, l0);
    write_commanded(dir, &req.profile, &cfg, &scale.reel)?;
    anyhow::ensure!(
        !*stop.borrow(),
        "stopped by the operator (Ctrl-C or the monitor's stop) before any motion"
    );
    Ok(Prepared {
        rig,
        plan,
        scale,
        closed,
    })
}

/// Phase 3 with Ctrl-C: a stop while placing drops the homing or move, and
/// both axes halt. Returns L1 at reel position 0 [m].
async fn place_or_stop<L: MotionLink>(
    rig: &mut Rig<L>,
    req: &RunRequest,
    stop: &watch::Receiver<bool>,
) -> anyhow::Result<f64> {
    let mut stopped = stop.clone();
    let placed = tokio::select! {
        r = place(rig, req) => r,
        _ = async {
            // No stop sender any more: never a stop.
            if stopped.wait_for(|s| *s).await.is_err() {
                std::future::pending::<()>().await;
            }
        } => Err(anyhow::anyhow!("stopped by the operator (Ctrl-C or the monitor's stop) while placing the rig")),
    };
    if placed.is_err() {
        for axis in [Axis::Slider, Axis::Reel] {
            let _ = rig.link_mut().send(HostMessage::Halt { axis }).await;
        }
    }
    placed.map_err(|e| e.context(PlacementFailed))
}

/// Phase 3, placing the rig: the slider homed and moved to R, the reel
/// homed and the climber driven to the profile's start (each when
/// configured). Returns L1 at reel position 0 [m]: the switch's, or the
/// profile's start where the operator placed the climber by hand.
async fn place<L: MotionLink>(rig: &mut Rig<L>, req: &RunRequest) -> anyhow::Result<f64> {
    let c = &req.rig.config;
    let l_start = req.profile.at(0.0).l1_m;
    if c.slider.enabled {
        let s = &c.slider;
        // Homed, position 0 is R at the switch.
        let slider = AxisScale::of(Axis::Slider, &rig.info.axes[Axis::Slider], s.home_switch_r_m);
        let speed = slider.steps_of(s.speed_mps);
        let h = rig
            .home(Axis::Slider, Direction::Backward, speed, slider.steps_of(0.5) as u32)
            .await
            .context("homing the slider")?;
        info!(steps = h.steps, switch_r_m = s.home_switch_r_m, "slider homed");
        let steps = slider.steps(s.r_m).round() as i64;
        rig.move_axis(Axis::Slider, steps, speed, slider.steps_of(s.accel_mps2))
            .await
            .context("moving the slider to R")?;
        info!(r_m = s.r_m, steps, "slider at R");
    } else {
        info!("slider skipped: slider.enabled = false, R stays where it is");
    }
    let Some(switch_l1) = c.reel.home_switch_l1_m else {
        info!(
            l1_start_m = l_start,
            "reel position 0 is L1 at the profile's start: the climber must be placed there by hand"
        );
        return Ok(l_start);
    };
    // Homed, position 0 is L1 at the switch.
    let reel = AxisScale::of(Axis::Reel, &rig.info.axes[Axis::Reel], switch_l1);
    let v = reel.steps_of(c.reel.home_speed_mps);
    let h = rig
        .home(
            Axis::Reel,
            Direction::Backward,
            v,
            reel.steps_of(req.rig.l_m() + 0.1) as u32,
        )
        .await
        .context("homing the reel")?;
    info!(
        steps = h.steps,
        switch_l1_m = switch_l1,
        "reel homed: position 0 is L1 at the switch"
    );
    let steps = reel.steps(l_start).round() as i64;
    rig.move_axis(Axis::Reel, steps, v, reel.steps_of(c.reel.max_accel_mps2))
        .await
        .context("driving the climber to the profile's start")?;
    info!(l1_m = l_start, steps, "climber at the profile's start");
    Ok(switch_l1)
}

type StreamResult = Result<(StreamReport, StreamEnd, StreamStats), AbortReason>;

/// Waits for the streamer; raises an emergency stop on the first fault,
/// the moment it is raised (the faults' channel, not a polled flag).
async fn supervise<L: Send + 'static>(
    mut streamer: tokio::task::JoinHandle<(Rig<L>, StreamResult)>,
    estop: oneshot::Sender<AbortReason>,
    shared: &Shared,
) -> anyhow::Result<(Rig<L>, StreamResult)> {
    let mut faults = shared.faults();
    let fault = tokio::select! {
        r = &mut streamer => return r.context("the streamer task failed"),
        f = faults.wait_for(Option::is_some) => f.ok().and_then(|f| f.clone()),
    };
    if let Some(f) = fault {
        error!(fault = %f, "fault: emergency stop");
        let _ = estop.send(f);
    }
    streamer.await.context("the streamer task failed")
}

/// Ctrl-C: the first is a controlled stop, a second one an emergency stop.
/// The monitor's stop button is a first Ctrl-C.
fn spawn_signal_handler(stop: watch::Sender<bool>, shared: Arc<Shared>, monitor: Option<Arc<crate::monitor::Hub>>) {
    if let Some(hub) = monitor {
        let (stop, shared, mut pressed) = (stop.clone(), shared.clone(), hub.stop_requests());
        tokio::spawn(async move {
            if pressed.wait_for(|p| *p).await.is_ok() && !*stop.borrow() {
                let _ = shared.stopped_from.set(StopSource::Monitor);
                let _ = stop.send(true);
            }
        });
    }
    tokio::spawn(async move {
        while tokio::signal::ctrl_c().await.is_ok() {
            if *stop.borrow() {
                shared.raise(AbortReason::Operator {
                    emergency: true,
                    from: StopSource::Terminal,
                });
            } else {
                warn!("Ctrl-C: controlled stop (reel halts, table ramps down); Ctrl-C again for an emergency stop");
                let _ = shared.stopped_from.set(StopSource::Terminal);
                let _ = stop.send(true);
            }
        }
    });
}

/// Stops the capture (it ends at the run's stop or window's end), then the
/// logger (it ends when the capture's and the streamer's senders are gone).
async fn close_workers(
    capture: Running<CaptureReport>,
    logger: Running<anyhow::Result<Logged>>,
    wait: Duration,
) -> anyhow::Result<(CaptureReport, Logged)> {
    let cap = capture.stop("capture thread", wait).await?;
    let logged = logger.stop("logger", wait).await??;
    Ok((cap, logged))
}
