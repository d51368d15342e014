//! The operator's live view: one status line (phase, run time, L1, live
//! th1/th2, link health), redrawn ten times a second. It reads the latest
//! status only, so a slow terminal never holds anything up. When stderr is
//! not a terminal the redrawn line is hidden; when stdout is not one either
//! (a log file, CI), the same line is printed to stdout every
//! [`PLAIN_EVERY_TICKS`] tenths of a second instead, prefixed `progress:`.

use std::io::IsTerminal;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};
use tokio::sync::watch;

use crate::link::session::Phase;

/// What the view shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// Current phase.
    pub phase: Phase,
    /// Run time (from the transit start) [s].
    pub t_s: f64,
    /// L1 from telemetry [m].
    pub l1_m: f64,
    /// Live th1, th2 [rad].
    pub theta_rad: Option<(f64, f64)>,
    /// Host seconds since the last telemetry.
    pub telemetry_age_s: f64,
    /// Frames tracked.
    pub frames: u64,
    /// Segments queued on the MCU's reel axis, from telemetry.
    pub reel_queue: u16,
    /// The streamer's latest wake-up between the last two telemetry samples [ms].
    pub jitter_ms: f64,
    /// From the latest estimate's frame exposure to the estimate [ms].
    pub estimate_latency_ms: f64,
}

impl Default for Status {
    fn default() -> Self {
        Self {
            phase: Phase::Connect,
            t_s: f64::NAN,
            l1_m: f64::NAN,
            theta_rad: None,
            telemetry_age_s: f64::NAN,
            frames: 0,
            reel_queue: 0,
            jitter_ms: f64::NAN,
            estimate_latency_ms: f64::NAN,
        }
    }
}

/// How often the plain progress line is printed [0.1 s ticks].
pub const PLAIN_EVERY_TICKS: u32 = 30;

/// Draws `status` until it is closed.
pub async fn show(mut status: watch::Receiver<Status>, enabled: bool) {
    let bar = if enabled {
        ProgressBar::new_spinner()
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template("{spinner} {msg}").unwrap_or_else(|_| ProgressStyle::default_spinner()));
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let plain = enabled && !std::io::stdout().is_terminal();
    let mut ticks = 0u32;
    loop {
        tokio::select! {
            r = status.changed() => if r.is_err() { break },
            _ = tick.tick() => {}
        }
        let s = *status.borrow();
        let theta = s.theta_rad.map_or("th1 --  th2 --".into(), |(a, b)| {
            format!("th1 {:+6.2}°  th2 {:+6.2}°", a.to_degrees(), b.to_degrees())
        });
        let line = format!(
            "{:<9} t {:+7.2} s  L1 {:.4} m  {theta}  frames {}  telemetry {:.0} ms ago",
            format!("{:?}", s.phase).to_lowercase(),
            s.t_s,
            s.l1_m,
            s.frames,
            1e3 * s.telemetry_age_s
        );
        ticks += 1;
        if plain && ticks.is_multiple_of(PLAIN_EVERY_TICKS) {
            println!("progress: {line}");
        }
        bar.set_message(line);
        bar.tick();
    }
    bar.finish_and_clear();
}

/// Every phase change is logged here, under one name: `phase`.
pub(super) fn phase(status: &watch::Sender<Status>, p: Phase, t_s: Option<f64>) {
    tracing::info!(phase = ?p, t_s, "state");
    status.send_modify(|s| s.phase = p);
}
