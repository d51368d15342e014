//! `run|dry-run --closed-loop`: a re-planning thread beside the stream.
//!
//! The live estimator's task forwards every tracked frame here (never
//! blocking: an unbounded channel). This thread, at normal priority (its
//! solves are CPU work the link must never wait on), keeps the last
//! frames, and every `replan_period_s` of the transit re-plans from them
//! ([`Controller`]); an accepted re-plan goes to the stream as a
//! [`Replacement`] and this thread waits for the MCU's answer. Every
//! re-plan is appended to `replans.jsonl` as it ends, with its profile when
//! it took.

use std::io::Write as _;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{bail, Context};
use serde::Serialize;
use tokio::sync::mpsc as tokio_mpsc;
use tracing::{info, warn};

use super::rig::ResolvedRig;
use super::rundir::RunDir;
use crate::clock::Clock;
use crate::closed_loop::{Controller, Executed, LoopConfig, RateEstimator, ReplanOutcome, ReplanRecord};
use crate::dynamics::Model;
use crate::link::session::{Replacement, Replacements};
use crate::plan::PlanRequest;
use crate::profile::{Direction, Profile, SampledProfile};

/// One tracked frame for the loop.
#[derive(Debug, Clone, Copy)]
pub(super) struct LoopFrame {
    /// Exposure [s of run time].
    pub t_s: f64,
    /// Raw th1, th2 [rad].
    pub theta_rad: [Option<f64>; 2],
    /// Exposure [host s], for the frame's age when the loop takes it.
    pub exposure_host_s: f64,
}

/// The closed loop's figures in `summary.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct ClosedLoopSummary {
    /// Re-plans started.
    pub replans: usize,
    /// In force from their cut.
    pub accepted: usize,
    /// Dropped: took longer than their lead.
    pub late: usize,
    /// Dropped: the solver failed (e.g. no solution within the reel's limits).
    pub failed: usize,
    /// Dropped: broke a limit or the tension bound.
    pub rejected: usize,
    /// Would have left more libration than the plan in force.
    pub worse: usize,
    /// Dropped: the MCU refused it as too late, or the stream was ending.
    pub not_delivered: usize,
    /// Re-solve time (one SQP iteration) [ms]: p50, p99, max.
    pub solve_ms: [Option<f64>; 3],
    /// The whole re-plan: prediction, re-solve, checks and the MCU's answer [ms]: p50, p99, max.
    pub total_ms: [Option<f64>; 3],
    /// The records: one JSON object per line.
    pub records: String,
}

/// The running loop.
pub(super) struct ClosedLoop {
    frames: mpsc::Sender<LoopFrame>,
    worker: JoinHandle<anyhow::Result<(Executed, Vec<ReplanRecord>)>>,
}

impl ClosedLoop {
    /// Starts the loop for `profile` on `rig`'s model; refuses (before any
    /// motion) a profile whose ends are not the model's transit ends.
    pub fn start(
        rig: &ResolvedRig,
        profile: &SampledProfile,
        cfg: LoopConfig,
        clock: Clock,
        dir: &RunDir,
    ) -> anyhow::Result<(Self, Replacements)> {
        let model = Model::new(&rig.params);
        let tf = profile.duration_s();
        let (a, b) = (profile.at(0.0).l1_m, profile.at(tf).l1_m);
        let direction = if b > a { Direction::Descent } else { Direction::Ascent };
        let (want_a, want_b) = direction.endpoints_m(model.l_m, model.e_m);
        if (a - want_a).abs() > 1e-3 || (b - want_b).abs() > 1e-3 {
            bail!(
                "--closed-loop: the profile runs from L1 = {a:.4} m to {b:.4} m, but the model's transit ends are \
                 {want_a:.4} m and {want_b:.4} m (L - e and e): a re-plan would steer to the model's ends"
            );
        }
        let req = PlanRequest::new(direction, tf);
        let limits = rig.limits();
        let path = dir.file("replans.jsonl");
        let mut file = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let (frames_tx, frames_rx) = mpsc::channel::<LoopFrame>();
        let (replace_tx, replace_rx) = tokio_mpsc::unbounded_channel();
        let plan = profile.clone();
        let worker = std::thread::Builder::new().name("closed-loop".into()).spawn(move || {
            let mut ctl = Controller::new(&model, &req, limits, cfg, plan);
            let mut window = RateEstimator::new(cfg.observer_window_s, cfg.diff_window_s);
            while let Ok(first) = frames_rx.recv() {
                // Frames that queued up while the last re-plan ran all go in;
                // the newest decides. Before the release (t < 0) the clamp
                // holds the subsatellite: not free libration, so not kept.
                let mut newest = None;
                for f in std::iter::once(first).chain(frames_rx.try_iter()) {
                    if let ([Some(a), Some(b)], true) = (f.theta_rad, f.t_s >= 0.0) {
                        window.push(f.t_s, [a, b]);
                        newest = Some(f);
                    }
                }
                let Some(f) = newest else { continue };
                let now = f.t_s + (clock.now_s() - f.exposure_host_s);
                if now >= tf || !ctl.due(now) {
                    continue;
                }
                let Some(est) = ctl.estimate(&window) else { continue };
                let record = ctl.replan(now, est, |cut_s, p| deliver(&replace_tx, cut_s, p)).clone();
                let profile = (record.outcome == ReplanOutcome::Accepted)
                    .then(|| ctl.executed().replans().last().map(|r| sampled(r.0, &r.1)))
                    .flatten();
                log(&record);
                let line = serde_json::to_string(&Line {
                    record: &record,
                    profile,
                })?;
                writeln!(file, "{line}")?;
                file.flush()?;
            }
            Ok(ctl.into_parts())
        })?;
        Ok((
            Self {
                frames: frames_tx,
                worker,
            },
            replace_rx,
        ))
    }

    /// Where the live estimator forwards frames.
    pub fn frames(&self) -> mpsc::Sender<LoopFrame> {
        self.frames.clone()
    }

    /// Ends the loop (the frame senders must be gone): the executed profile and the figures.
    pub fn finish(self) -> anyhow::Result<(Executed, ClosedLoopSummary)> {
        drop(self.frames);
        let (executed, records) = self
            .worker
            .join()
            .map_err(|_| anyhow::anyhow!("the closed-loop thread panicked"))??;
        let count = |f: &dyn Fn(&ReplanOutcome) -> bool| records.iter().filter(|r| f(&r.outcome)).count();
        let pct = |v: Vec<f64>| crate::quantile::p50_p99_max(v);
        let solved: Vec<&ReplanRecord> = records.iter().filter(|r| r.solve_ms > 0.0).collect();
        let summary = ClosedLoopSummary {
            replans: records.len(),
            accepted: count(&|o| *o == ReplanOutcome::Accepted),
            late: count(&|o| matches!(o, ReplanOutcome::Late { .. })),
            failed: count(&|o| matches!(o, ReplanOutcome::Failed { .. })),
            rejected: count(&|o| matches!(o, ReplanOutcome::Rejected { .. })),
            worse: count(&|o| *o == ReplanOutcome::Worse),
            not_delivered: count(&|o| *o == ReplanOutcome::NotDelivered),
            solve_ms: pct(solved.iter().map(|r| r.solve_ms).collect()),
            total_ms: pct(solved.iter().map(|r| r.total_ms).collect()),
            records: "replans.jsonl".into(),
        };
        Ok((executed, summary))
    }
}

/// Hands a re-plan to the stream and waits for the MCU's answer.
fn deliver(tx: &tokio_mpsc::UnboundedSender<Replacement>, cut_s: f64, profile: &SampledProfile) -> bool {
    let (reply, answer) = mpsc::channel();
    let r = Replacement {
        cut_s,
        profile: profile.clone(),
        reply,
    };
    if tx.send(r).is_err() {
        return false;
    }
    answer.recv_timeout(Duration::from_secs(2)).unwrap_or(false)
}

fn log(r: &ReplanRecord) {
    match &r.outcome {
        ReplanOutcome::Accepted => info!(
            cut_s = r.cut_s,
            solve_ms = r.solve_ms,
            total_ms = r.total_ms,
            "re-plan in force"
        ),
        other => warn!(cut_s = r.cut_s, outcome = ?other, "re-plan dropped: the plan runs on"),
    }
}

/// One line of `replans.jsonl`.
#[derive(Serialize)]
struct Line<'a> {
    #[serde(flatten)]
    record: &'a ReplanRecord,
    /// The profile in force from the cut, every 50 ms (times from the transit start).
    #[serde(skip_serializing_if = "Option::is_none")]
    profile: Option<Knots>,
}

#[derive(Serialize)]
struct Knots {
    t_s: Vec<f64>,
    l1_m: Vec<f64>,
    l1dot_mps: Vec<f64>,
    l1ddot_mps2: Vec<f64>,
}

fn sampled(cut_s: f64, p: &SampledProfile) -> Knots {
    let n = (p.duration_s() / 0.05).ceil().max(1.0) as usize;
    let pts: Vec<(f64, crate::profile::ProfilePoint)> = (0..=n)
        .map(|k| {
            let t = (p.duration_s() * k as f64 / n as f64).min(p.duration_s());
            (cut_s + t, p.at(t))
        })
        .collect();
    Knots {
        t_s: pts.iter().map(|x| x.0).collect(),
        l1_m: pts.iter().map(|x| x.1.l1_m).collect(),
        l1dot_mps: pts.iter().map(|x| x.1.l1dot_mps).collect(),
        l1ddot_mps2: pts.iter().map(|x| x.1.l1ddot_mps2).collect(),
    }
}
