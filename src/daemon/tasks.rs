//! The daemon's small tasks: the streamer's event handler (logging, the
//! view, the capture timebase), the live estimator, and the timing summary.

use std::sync::Arc;

use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use super::capture::{CaptureRow, RunClock, Shared};
use super::closed_loop::LoopFrame;
use super::display::Status;
use super::outcome::{AbortReason, RunStatus};
use super::phases::phase;
use super::phases::{self, Event, Phase, Schedule};
use super::rundir::LogMsg;
use super::summary::Timing;
use firmware_protocol::message::Axis;

use crate::clock::{Clock, McuHz};
use crate::filter::LiveEstimator;
use crate::link::scale::RigScale;
use crate::link::session::{StreamEvent, StreamReport, StreamStats};

/// What the event handler needs to turn telemetry into units and phases.
#[derive(Debug, Clone, Copy)]
pub(super) struct Plan {
    /// The axes' scales, the reel's origin from the placement.
    pub scale: RigScale,
    /// The clamp releases this long before the transit [s].
    pub release_lead_s: f64,
}

/// The streamer's event handler: logs, updates the view, sets the capture timebase. Never blocks.
pub(super) fn event_handler(
    shared: Arc<Shared>,
    log: mpsc::Sender<LogMsg>,
    status: watch::Sender<Status>,
    units: Plan,
    clock: Clock,
) -> impl FnMut(StreamEvent) + Send {
    let mut h = Handler {
        shared,
        log,
        status,
        units,
        clock,
        report: None,
        plan: None,
    };
    move |e| h.handle(e)
}

/// What the event handler keeps between events.
struct Handler {
    shared: Arc<Shared>,
    log: mpsc::Sender<LogMsg>,
    status: watch::Sender<Status>,
    units: Plan,
    clock: Clock,
    /// The placed plan, once streamed.
    report: Option<StreamReport>,
    /// Its schedule and the phase it is in.
    plan: Option<(Schedule, Phase)>,
}

impl Handler {
    fn handle(&mut self, e: StreamEvent) {
        match e {
            StreamEvent::Planned(r) => self.planned(r),
            StreamEvent::ClockFit(fit) => {
                if let (Some(r), Ok(mut g)) = (&self.report, self.shared.run_clock.lock()) {
                    *g = Some(RunClock {
                        transit_start_clock: r.reel.start_clock as f64,
                        clock_hz: f64::from(r.clock_hz),
                        fit,
                    });
                }
            }
            StreamEvent::Stopping { clock } => {
                self.phase_event(Event::Clock(clock as f64));
                self.phase_event(Event::OperatorStop);
            }
            StreamEvent::Steady { measured_radps } => info!(measured_radps, "table at a steady rate"),
            StreamEvent::Replaced {
                cut_clock,
                last_step_clock,
                position,
                segments,
            } => info!(
                cut_s = self.run_s(cut_clock),
                last_kept_step_s = self.run_s(last_step_clock),
                position,
                segments,
                "a closed-loop re-plan took over the reel"
            ),
            StreamEvent::ReplaceRefused { cut_clock } => {
                warn!(
                    cut_s = self.run_s(cut_clock),
                    "the MCU refused a re-plan as too late: the plan runs on"
                );
            }
            StreamEvent::ActionRan {
                action,
                scheduled,
                clock,
            } => {
                let hz = report_hz(&self.report);
                let late_ms = (scheduled > 0).then(|| McuHz(hz).secs(clock as f64 - scheduled as f64) * 1e3);
                info!(?action, scheduled, clock, late_ms, "the MCU ran a timed action");
                self.phase_event(Event::Clock(clock as f64));
            }
            StreamEvent::Telemetry(t) => self.telemetry(t),
        }
    }

    /// Run time of MCU clock `c` [s], once the plan is placed.
    fn run_s(&self, c: u64) -> f64 {
        self.report.as_ref().map_or(f64::NAN, |r| r.run_time_s(c as f64))
    }

    fn phase_event(&mut self, ev: Event) {
        on_phase(&self.status, &self.report, &mut self.plan, ev);
    }

    /// The plan is placed: the capture's window, the schedule, phase SpinUp.
    fn planned(&mut self, r: StreamReport) {
        let hz = f64::from(r.clock_hz);
        let from = r.run_time_s(r.shaft.start_clock as f64);
        let until = r.run_time_s(r.shaft.start_clock as f64 + McuHz(hz).ticks_f(r.motion.duration_s()));
        self.shared.set_from(from);
        self.shared.set_until(until);
        info!(
            spin_up_from_s = from,
            rest_at_s = until,
            "motion planned (run time: seconds from the transit start)"
        );
        let sched = Schedule::of(&r, self.units.release_lead_s);
        self.plan = Some((sched, Phase::SpinUp));
        phase(&self.status, Phase::SpinUp, Some(r.run_time_s(sched.spin_up)));
        self.report = Some(r);
    }

    /// A telemetry sample: the phase, the shaft feed, the logger (a full
    /// logger is a fault: nothing acquired is dropped), the view.
    fn telemetry(&mut self, t: crate::link::session::Telemetry) {
        self.phase_event(Event::Clock(t.clock as f64));
        let Some(r) = &self.report else { return };
        let t_run = r.run_time_s(t.clock as f64);
        let scale = self.units.scale;
        let l1 = scale.reel.value(f64::from(t.position[Axis::Reel]));
        let shaft = scale.shaft.value(f64::from(t.position[Axis::MainShaft]));
        self.shared.shaft.send(t_run, shaft);
        if let Err(mpsc::error::TrySendError::Full(_)) = self.log.try_send(LogMsg::Telemetry(t, t_run, l1, shaft)) {
            self.shared.raise(AbortReason::Logger {
                detail: "it cannot keep up with telemetry: stopping rather than losing data".into(),
            });
        }
        let age = self.clock.now_s() - t.host_s;
        self.status.send_modify(|s| {
            s.t_s = t_run;
            s.l1_m = l1;
            s.telemetry_age_s = age;
        });
    }
}

/// Moves the phase on by `ev` and logs a change, at the phase's scheduled start.
fn on_phase(status: &watch::Sender<Status>, r: &Option<StreamReport>, plan: &mut Option<(Schedule, Phase)>, ev: Event) {
    let (Some(r), Some((sched, p))) = (r, plan.as_mut()) else {
        return;
    };
    let q = phases::next(*p, sched, ev);
    if q != *p {
        *p = q;
        let at = match ev {
            Event::Clock(now) => Some(sched.start_of(q).unwrap_or(now)),
            _ => None,
        };
        phase(status, q, at.map(|a| r.run_time_s(a)));
    }
}

fn report_hz(r: &Option<StreamReport>) -> f64 {
    r.as_ref().map_or(1e6, |r| f64::from(r.clock_hz))
}

/// The live estimator: a causal Kalman estimate per angle for the view, and
/// the camera-to-estimate latency [s] of every frame.
pub(super) async fn estimate(
    mut rx: mpsc::Receiver<CaptureRow>,
    status: watch::Sender<Status>,
    clock: Clock,
    closed_loop: Option<std::sync::mpsc::Sender<LoopFrame>>,
) -> Vec<f64> {
    let (mut e1, mut e2) = (LiveEstimator::new(0.5, 1e-6), LiveEstimator::new(0.5, 1e-6));
    let mut latency = Vec::new();
    while let Some(r) = rx.recv().await {
        let t = r.track.t_s;
        if let Some(tx) = &closed_loop {
            // Never blocks; a loop that has ended just stops listening.
            let _ = tx.send(LoopFrame {
                t_s: t,
                theta_rad: r.raw,
                exposure_host_s: r.exposure_host_s,
            });
        }
        let a = e1.update(t, r.raw[0]);
        let b = e2.update(t, r.raw[1]);
        latency.push(clock.now_s() - r.exposure_host_s);
        status.send_modify(|s| {
            s.theta_rad = a.zip(b);
            s.frames += 1;
        });
    }
    latency
}

pub(super) fn timing(
    rig_s: f64,
    stats: &StreamStats,
    wall_s: f64,
    latency: &[f64],
    clock_hz: f64,
    status: RunStatus,
) -> Timing {
    let pct = |v: &[f64], scale: f64| -> Option<[f64; 3]> {
        let [p50, p99, max] = crate::quantile::p50_p99_max(v.iter().map(|x| x * scale));
        Some([p50?, p99?, max?])
    };
    Timing {
        rig_time_s: rig_s,
        wall_time_s: wall_s,
        speedup: (status == RunStatus::Completed).then_some(rig_s / wall_s),
        streaming_jitter_ms: pct(&stats.lateness_s, 1e3),
        min_segment_lead_ms: (stats.segments_sent > 0).then_some(1e3 * stats.min_lead_s),
        min_queue_ahead_ms: stats
            .min_ahead_s
            .is_finite()
            .then_some(1e3 * stats.min_ahead_s)
            .filter(|_| stats.segments_sent > 0),
        queue_cover_ms: Some(1e3 * stats.queue_cover_s).filter(|c| c.is_finite() && stats.segments_sent > 0),
        release_error_ms: stats.release.and_then(|r| r.error_s(clock_hz)).map(|e| e * 1e3),
        camera_to_estimate_ms: pct(latency, 1e3),
        segments_sent: stats.segments_sent,
    }
}
