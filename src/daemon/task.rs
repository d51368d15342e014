//! The run's tasks have one lifecycle, as copper-rs's tasks do: a task value
//! owns its inputs (channel receivers) and outputs (senders); `spawn` starts
//! it; it processes until its inputs close (or the run's stop tells it to);
//! and [`Running::stop`] joins it, within a deadline, for what it made.
//!
//! The tasks: capture and track ([`super::capture::CaptureTask`], a thread:
//! OpenCV never runs on the executor), log ([`LoggerTask`], a blocking
//! thread), estimate ([`EstimatorTask`], async), stream (the stream core's
//! driver, supervised by the run) and re-plan
//! ([`super::closed_loop::ClosedLoop`], a thread).

use std::time::Duration;

use anyhow::Context;
use tokio::sync::{mpsc, watch};

use super::closed_loop::LoopFrame;
use super::display::Status;
use super::records::{CaptureRow, LogMsg};
use super::rundir::{logger, Logged, RunDir};
use crate::clock::Clock;
use crate::filter::LiveEstimator;

/// A started task, to be stopped for its result.
#[derive(Debug)]
pub(super) enum Running<R> {
    /// On an OS thread of its own.
    Thread(std::thread::JoinHandle<R>),
    /// On the async runtime (or its blocking pool).
    Task(tokio::task::JoinHandle<R>),
}

impl<R: Send + 'static> Running<R> {
    /// Waits up to `wait` for the task to end (its inputs closed) and returns
    /// its result; a panic or an overrun is an error naming the task.
    pub async fn stop(self, name: &str, wait: Duration) -> anyhow::Result<R> {
        match self {
            Self::Thread(h) => {
                let h = tokio::task::spawn_blocking(move || h.join());
                match tokio::time::timeout(wait, h).await {
                    Ok(Ok(Ok(r))) => Ok(r),
                    Ok(_) => Err(anyhow::anyhow!("the {name} panicked")),
                    Err(_) => Err(anyhow::anyhow!("the {name} did not finish within {wait:?}")),
                }
            }
            Self::Task(h) => match tokio::time::timeout(wait, h).await {
                Ok(r) => r.with_context(|| format!("the {name} panicked")),
                Err(_) => Err(anyhow::anyhow!("the {name} did not finish within {wait:?}")),
            },
        }
    }
}

/// The logger: every telemetry sample and tracked frame into the run
/// directory, flushed per burst. Ends when every sender is gone.
pub(super) struct LoggerTask {
    /// Where the files go.
    pub dir: RunDir,
    /// What to write (never dropped by the senders: a full channel is a fault).
    pub rx: mpsc::Receiver<LogMsg>,
    /// A dry-run: also `truth.csv`.
    pub truth: bool,
}

impl LoggerTask {
    /// Starts it on the blocking pool (file writes never hold the executor).
    pub fn spawn(self) -> Running<anyhow::Result<Logged>> {
        Running::Task(tokio::task::spawn_blocking(move || {
            logger(&self.dir, self.rx, self.truth)
        }))
    }
}

/// The live estimator: a causal estimate per angle for the view, each frame
/// handed on to the closed loop, and the camera-to-estimate latency [s] of
/// every frame. Ends when the capture's sender is gone.
pub(super) struct EstimatorTask {
    /// Tracked frames from the capture (it drops them when this is behind).
    pub rx: mpsc::Receiver<CaptureRow>,
    /// The operator's view.
    pub status: watch::Sender<Status>,
    /// The host clock, for the latency.
    pub clock: Clock,
    /// The closed loop's frames, when it runs.
    pub closed_loop: Option<std::sync::mpsc::Sender<LoopFrame>>,
}

impl EstimatorTask {
    /// Starts it on the runtime.
    pub fn spawn(self) -> Running<Vec<f64>> {
        Running::Task(tokio::spawn(self.run()))
    }

    async fn run(self) -> Vec<f64> {
        let Self {
            mut rx,
            status,
            clock,
            closed_loop,
        } = self;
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
            let late_s = clock.now_s() - r.exposure_host_s;
            latency.push(late_s);
            status.send_modify(|s| {
                s.theta_rad = a.zip(b);
                s.frames += 1;
                s.estimate_latency_ms = 1e3 * late_s;
            });
        }
        latency
    }
}
