//! The live monitor's feed (`run` / `dry-run --monitor`): the run's status
//! and the link's health ten times a second, every tracked frame, the camera
//! at [`crate::monitor::CAMERA_HZ`], the plan with the model's prediction,
//! and the end. Everything goes through [`Hub`], whose publishing never
//! waits: the monitor is one more sink of the run's data and takes nothing
//! from its timing.

use std::sync::Arc;
use std::time::Duration;

use opencv::core::Vector;
use opencv::imgcodecs;
use tokio::sync::watch;

use super::display::Status;
use super::records::CaptureRow;
use crate::clock::Clock;
use crate::dynamics::{Model, ModelParams};
use crate::link::health::LinkHealth;
use crate::monitor::{self, CameraFrame, Hub, Plan, Update};
use crate::profile::{Profile, SampledProfile};
use crate::simulate::{simulate, SimOptions};
use crate::vision::pixels::Pixels;

/// How often the status goes to the page.
const STATUS_EVERY: Duration = Duration::from_millis(100);

/// The plan's spacing on the page [s].
const PLAN_STEP_S: f64 = 0.02;

/// Publishes the status and the link's health every [`STATUS_EVERY`] until
/// the status is closed.
pub(super) async fn status(rx: watch::Receiver<Status>, hub: Arc<Hub>, health: Option<Arc<LinkHealth>>) {
    let mut tick = tokio::time::interval(STATUS_EVERY);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tick.tick().await;
        if rx.has_changed().is_err() {
            break;
        }
        let s = *rx.borrow();
        hub.publish(&Update::Status(page_status(&s, health.as_deref())));
    }
}

/// The plan, and the rig model's θ1, θ2 on it, to the page (once, before
/// the motion; a page that connects later gets it first).
pub(super) fn plan(profile: &SampledProfile, params: &ModelParams, observe_s: f64, hub: &Hub) {
    let tf = profile.duration_s();
    let opts = SimOptions {
        samples: ((tf / PLAN_STEP_S).ceil() as usize).max(2) + 1,
        observe_s,
        ..SimOptions::default()
    };
    match simulate(&Model::new(params), profile, &opts) {
        Ok(traj) => hub.publish(&Update::Plan(Plan {
            t_s: traj.samples.iter().map(|x| x.t_s).collect(),
            l1_m: traj.samples.iter().map(|x| x.profile.l1_m).collect(),
            theta_rad: [0, 1].map(|j| traj.samples.iter().map(|x| x.angles[j]).collect()),
        })),
        Err(e) => tracing::warn!(error = %e, "the monitor shows no model prediction: the model did not integrate"),
    }
}

/// What the capture thread publishes: each tracked frame, and the camera's
/// image at most [`monitor::CAMERA_HZ`].
#[derive(Debug, Clone)]
pub struct FrameFeed {
    /// Where to.
    pub hub: Arc<Hub>,
    /// The clock frames' exposures are on (the link's).
    pub clock: Clock,
}

impl FrameFeed {
    /// One tracked frame; its image when one is due.
    pub(super) fn frame(&self, pixels: &Pixels, row: &CaptureRow) {
        let age_ms = 1e3 * (self.clock.now_s() - row.exposure_host_s);
        let exposure_unix_ms = crate::clock::unix_ms_now() - age_ms;
        let px = |o: Option<crate::vision::track::Observation>| o.map(|o| [o.u_px, o.v_px]);
        let markers = [px(row.track.climber), px(row.track.sub)];
        self.hub.publish(&Update::Frame {
            frame: row.track.frame,
            t_s: row.track.t_s,
            theta_rad: row.raw,
            markers,
            exposure_unix_ms,
        });
        if !self.hub.camera_due() {
            return;
        }
        match jpeg(pixels) {
            Ok(jpeg) => self.hub.camera(CameraFrame {
                frame: row.track.frame,
                jpeg,
                markers,
                exposure_unix_ms,
            }),
            Err(e) => tracing::debug!(error = %e, "a frame for the monitor did not encode"),
        }
    }
}

/// The frame as JPEG: the camera's own bytes, or encoded (quality 80).
fn jpeg(pixels: &Pixels) -> opencv::Result<Arc<[u8]>> {
    if let Some(data) = pixels.jpeg_data() {
        return Ok(data.into());
    }
    let image = match pixels {
        Pixels::Image(m) => m,
        Pixels::Borrowed(m) => *m,
        Pixels::Jpeg(_) => return Ok(Arc::from(&[][..])),
    };
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 80]);
    imgcodecs::imencode(".jpg", image, &mut buf, &params)?;
    Ok(buf.as_slice().into())
}

/// The view's status as the page shows it.
fn page_status(s: &Status, health: Option<&LinkHealth>) -> monitor::Status {
    let h = health.map(LinkHealth::take);
    monitor::Status {
        phase: format!("{:?}", s.phase).to_lowercase(),
        t_s: s.t_s,
        l1_m: s.l1_m,
        theta_rad: s.theta_rad.map(|(a, b)| [a, b]),
        frames: s.frames,
        telemetry_age_ms: 1e3 * s.telemetry_age_s,
        reel_queue: s.reel_queue,
        jitter_ms: s.jitter_ms,
        estimate_latency_ms: s.estimate_latency_ms,
        host_silence_ms: h.map(|h| h.host_silence_ms),
        host_silence_max_ms: h.map(|h| h.host_silence_max_ms),
        retransmitted: h.map(|h| h.retransmitted),
    }
}
