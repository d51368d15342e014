//! The streamer's event handler (logging, the view, the capture timebase)
//! and the timing summary.

use std::sync::Arc;

use tokio::sync::{mpsc, watch};
use tracing::{info, warn};

use super::capture::{RunClock, Shared};
use super::display::phase;
use super::display::Status;
use super::outcome::{AbortReason, RunStatus};
use super::rundir::LogMsg;
use super::summary::Timing;
use firmware_protocol::message::Axis;

use crate::clock::{Clock, McuHz};
use crate::csv_rows::run::MotionRow;
use crate::link::scale::RigScale;
use crate::link::session::{StreamEvent, StreamReport, StreamStats};

/// The streamer's event handler: logs, updates the view, sets the capture timebase. Never blocks.
pub(super) fn event_handler(
    shared: Arc<Shared>,
    log: mpsc::Sender<LogMsg>,
    status: watch::Sender<Status>,
    scale: RigScale,
    clock: Clock,
) -> impl FnMut(StreamEvent) + Send {
    let mut h = Handler {
        shared,
        log,
        status,
        scale,
        clock,
        report: None,
    };
    move |e| h.handle(e)
}

/// What the event handler keeps between events.
struct Handler {
    shared: Arc<Shared>,
    log: mpsc::Sender<LogMsg>,
    status: watch::Sender<Status>,
    /// The axes' scales, the reel's origin from the placement.
    scale: RigScale,
    clock: Clock,
    /// The placed plan, once streamed.
    report: Option<StreamReport>,
}

impl Handler {
    fn handle(&mut self, e: StreamEvent) {
        match e {
            StreamEvent::Planned(r) => self.planned(r),
            StreamEvent::Phase { phase: p, start_clock } => {
                phase(&self.status, p, start_clock.map(|c| self.run_s_f(c)));
            }
            StreamEvent::ClockFit(fit) => {
                if let (Some(r), Ok(mut g)) = (&self.report, self.shared.run_clock.lock()) {
                    *g = Some(RunClock {
                        transit_start_clock: r.reel.start_clock as f64,
                        clock_hz: f64::from(r.clock_hz),
                        fit,
                    });
                }
            }
            StreamEvent::Stopping { clock } => info!(stop_s = self.run_s(clock), "stopping"),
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
            }
            StreamEvent::Jitter { late_max_s } => self.status.send_modify(|s| s.jitter_ms = 1e3 * late_max_s),
            StreamEvent::Telemetry(t) => self.telemetry(t),
        }
    }

    /// Run time of MCU clock `c` [s], once the plan is placed.
    fn run_s(&self, c: u64) -> f64 {
        self.run_s_f(c as f64)
    }

    /// Run time of a fractional MCU clock [s].
    fn run_s_f(&self, c: f64) -> f64 {
        self.report.as_ref().map_or(f64::NAN, |r| r.run_time_s(c))
    }

    /// The plan is placed: the capture's window.
    fn planned(&mut self, r: StreamReport) {
        let hz = f64::from(r.clock_hz);
        let from = r.run_time_s(r.shaft.start_clock as f64);
        let until = r.run_time_s(r.shaft.start_clock as f64 + McuHz(hz).ticks_f(r.motion.duration_s()));
        self.shared.set_from(from);
        self.shared.set_until(until);
        self.record_origin(&r);
        info!(
            spin_up_from_s = from,
            rest_at_s = until,
            "motion planned (run time: seconds from the transit start)"
        );
        self.report = Some(r);
    }

    /// Run time 0 on the MCU clock and each axis's scale, for the readers of
    /// the executed motion (`motion.csv`).
    fn record_origin(&self, r: &StreamReport) {
        let now = self.clock.now_s();
        let origin = MotionRow {
            clock_hz: Some(r.clock_hz),
            ..MotionRow::at(now, "origin", None, Some(r.reel.start_clock))
        };
        let s = self.scale;
        let scales = [
            (Axis::Reel, s.reel),
            (Axis::MainShaft, s.shaft),
            (Axis::Slider, s.slider),
        ]
        .map(|(a, sc)| MotionRow {
            steps_per_unit: Some(sc.steps_per_unit()),
            value_at_zero: Some(sc.value(0.0)),
            ..MotionRow::at(now, "scale", Some(a), None)
        });
        for row in std::iter::once(origin).chain(scales) {
            if let Err(mpsc::error::TrySendError::Full(_)) = self.log.try_send(LogMsg::Motion(row)) {
                self.shared.raise(AbortReason::Logger {
                    detail: "it cannot keep up with the motion record: stopping rather than losing data".into(),
                });
            }
        }
    }

    /// A telemetry sample: the shaft feed, the logger (a full logger is a
    /// fault: nothing acquired is dropped), the view.
    fn telemetry(&mut self, t: crate::link::session::Telemetry) {
        let Some(r) = &self.report else { return };
        let t_run = r.run_time_s(t.clock as f64);
        let scale = self.scale;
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
            s.reel_queue = t.queue_depth[Axis::Reel];
        });
    }
}

fn report_hz(r: &Option<StreamReport>) -> f64 {
    r.as_ref().map_or(1e6, |r| f64::from(r.clock_hz))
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
