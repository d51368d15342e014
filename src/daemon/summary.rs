//! The end of a run: the zero-phase pipeline over the live tracking, the
//! summary (terminal angles, residual libration, the model's prediction for
//! the same profile, the simulator's truth in a dry-run, reel accuracy and
//! timing health), `summary.json` and the plots.

use firmware_protocol::message::Axis;
use serde::Serialize;

use super::capture::{CaptureReport, CaptureRow};
#[cfg(test)]
use super::outcome::StopSource;
use super::outcome::{AbortReason, RunStatus};
use super::rundir::{Logged, RunDir};
use crate::dynamics::Model;
use crate::link::scale::AxisScale;
use crate::plot::{plot_panels, Dash, Series};
use crate::profile::Profile;
use crate::reproduce::Metrics;
use crate::simulate::{simulate, SimOptions};
use crate::vision::replay::{filter_tracks, write_tracking_csv, ReplayOptions, Row};
use crate::vision::Calibration;

/// `summary.json`.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Summary {
    /// Running, completed or aborted.
    pub status: RunStatus,
    /// Why it aborted, typed.
    pub abort: Option<AbortReason>,
    /// Why it aborted, in words (and any note on an incomplete summary).
    pub reason: Option<String>,
    /// `run` (hardware) or `dry-run` (simulated rig).
    pub kind: String,
    /// Transit time tf [s].
    pub transit_s: f64,
    /// Observation after the transit [s].
    pub observe_s: f64,
    /// Filtered th1, th2 at tf [rad].
    pub theta_tf_rad: [Option<f64>; 2],
    /// Residual libration amplitude: largest filtered |th1|, |th2| over the observation after tf [rad].
    pub residual_amplitude_rad: [Option<f64>; 2],
    /// The rig model's prediction for the same profile.
    pub model: Option<ModelComparison>,
    /// The simulator's true angles against the camera (dry-run).
    pub truth: Option<TruthComparison>,
    /// Realised reel position against the plan.
    pub reel: ReelCheck,
    /// Camera and tracking.
    pub camera: CameraStats,
    /// Timing.
    pub timing: Timing,
    /// The link as the simulated MCU saw it (dry-run on the built-in MCU).
    pub mcu_link: Option<McuLink>,
    /// The closed loop's re-plans (`--closed-loop`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_loop: Option<super::closed_loop::ClosedLoopSummary>,
}

impl Summary {
    /// The summary of a run of `kind` that has just started (`running`).
    pub fn started(kind: &str) -> Self {
        Self {
            kind: kind.into(),
            ..Self::default()
        }
    }

    /// The run's end, the one place its status is set: completed with no
    /// reason, stopped (the operator's controlled stop), or aborted. A second abort (closing the records failed after
    /// the run had aborted) keeps the first as the typed reason and adds
    /// itself to the words.
    pub fn end(&mut self, abort: Option<AbortReason>) {
        let Some(why) = abort else {
            self.status = RunStatus::Completed;
            return;
        };
        self.reason = Some(match self.reason.take().filter(|_| self.abort.is_some()) {
            Some(first) => format!("{first}; then {why}"),
            None => why.to_string(),
        });
        // A controlled stop is `stopped`; anything besides or after it, `aborted`.
        let stop = matches!(why, AbortReason::Operator { emergency: false, .. });
        self.status = if stop && self.abort.is_none() {
            RunStatus::Stopped
        } else {
            RunStatus::Aborted
        };
        self.abort.get_or_insert(why);
    }

    /// Writes `summary.json` into `dir`, replacing it whole (a crash leaves
    /// the last one written): the one place it is written.
    pub fn write(&self, dir: &RunDir) -> anyhow::Result<()> {
        dir.replace("summary.json", &serde_json::to_string_pretty(self)?)
    }
}

/// The link as the simulated MCU saw it, (`mcu_link` in `summary.json` of a
/// dry-run; `tetherlab-sim --report`). Measured on the MCU's clock, where the
/// watchdog counts.
#[derive(Debug, Clone, PartialEq, Default, Serialize, serde::Deserialize)]
pub struct McuLink {
    /// Silences between intact host frames [ms of the watchdog's time: wall
    /// time, also in a fast dry-run]: p50, p99, p100.
    pub host_gap_ms: [Option<f64>; 3],
    /// How many silences were measured.
    pub host_gaps: usize,
    /// The firmware core's own longest silence [ms] (every frame, not sampled).
    pub longest_host_silence_ms: f64,
    /// The longest silence less the simulator's own stalls within it [ms]:
    /// what a real MCU, whose receive interrupt never stalls, would have
    /// seen. A late simulator thread inflates `longest_host_silence_ms`
    /// (the host's frames wait in the pty), not this.
    #[serde(default)]
    pub longest_host_silence_awake_ms: f64,
    /// The simulator loop's longest pass [ms] (wall time).
    pub longest_loop_gap_ms: f64,
    /// Shutdowns `(reason, MCU clock)`.
    pub shutdowns: Vec<(String, u64)>,
    /// Host frames beyond the receive window.
    pub rx_overruns: u32,
    /// Corrupt byte runs.
    pub bad_frames: u32,
}

/// Model against measurement.
#[derive(Debug, Clone, Serialize, Default)]
pub struct ModelComparison {
    /// Model th1, th2 at tf [rad].
    pub theta_tf_rad: [f64; 2],
    /// Model residual amplitude after tf [rad].
    pub residual_amplitude_rad: [f64; 2],
    /// RMS of filtered measurement minus model over the transit and observation [rad].
    pub rms_measured_minus_model_rad: [Option<f64>; 2],
}

/// Camera against the simulator's truth.
#[derive(Debug, Clone, Serialize, Default)]
pub struct TruthComparison {
    /// RMS of the zero-phase filtered camera angles minus truth [rad].
    pub rms_filtered_rad: [f64; 2],
    /// RMS of the raw camera angles minus truth [rad].
    pub rms_raw_rad: [f64; 2],
    /// RMS of truth minus the rig model's prediction for the same profile,
    /// from the transit start to the end of the observation [rad]: how
    /// faithfully the simulated rig follows the model the plans are made on.
    pub rms_truth_minus_model_rad: [f64; 2],
    /// Frames compared.
    pub samples: usize,
}

/// Reel position from telemetry against the commanded profile.
#[derive(Debug, Clone, Serialize, Default)]
pub struct ReelCheck {
    /// Largest |executed - commanded| from the transit start on [steps].
    pub max_error_steps: Option<f64>,
    /// Telemetry samples compared.
    pub samples: usize,
    /// Last L1 from telemetry [m].
    pub final_l1_m: Option<f64>,
}

/// Frames and tracking.
#[derive(Debug, Clone, Serialize, Default)]
pub struct CameraStats {
    /// Frames recorded.
    pub frames: u64,
    /// Gaps `(after_frame, missing)`.
    pub gaps: Vec<(u64, u64)>,
    /// Frames missing in total.
    pub frames_missing: u64,
    /// Of those, frames the host dropped undecoded because tracking was behind.
    pub frames_shed: u64,
    /// Climber found [%].
    pub climber_found_pct: f64,
    /// Subsatellite found [%].
    pub sub_found_pct: f64,
    /// Filter sample rate [Hz].
    pub sample_rate_hz: f64,
    /// Why capture stopped early.
    pub error: Option<String>,
}

/// Timing health.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Timing {
    /// The experiment on the rig's clock, spin-up to rest [s].
    pub rig_time_s: f64,
    /// The same on the wall clock [s].
    pub wall_time_s: f64,
    /// rig / wall (> 1: faster than real time); none for an aborted run.
    pub speedup: Option<f64>,
    /// Streamer wake-up lateness p50, p99, max [ms]; none without samples.
    pub streaming_jitter_ms: Option<[f64; 3]>,
    /// Executed minus scheduled MCU clock of the clamp release, as the MCU reported it [ms].
    pub release_error_ms: Option<f64>,
    /// Smallest lead of a segment over its first step [ms]: how long a
    /// stalled host could have gone on; none if no segment went out.
    pub min_segment_lead_ms: Option<f64>,
    /// Smallest motion the MCU had queued ahead of its clock while more was
    /// to come [ms]: the longest host stall this run could have bridged.
    pub min_queue_ahead_ms: Option<f64>,
    /// The least time full MCU queues cover on this plan [ms] (the plan is
    /// refused below 250 ms: a 200 ms host stall must not underrun it).
    pub queue_cover_ms: Option<f64>,
    /// Camera exposure to live estimate, p50, p99, max [ms].
    pub camera_to_estimate_ms: Option<[f64; 3]>,
    /// Segments sent.
    pub segments_sent: u64,
}

/// What the summary needs.
#[derive(Debug)]
pub struct Inputs<'a> {
    /// Run directory.
    pub dir: &'a RunDir,
    /// The calibration.
    pub cal: &'a Calibration,
    /// Filter settings.
    pub filter: ReplayOptions,
    /// The rig model.
    pub model: &'a Model,
    /// The profile the reel was commanded (with the closed loop: the plan,
    /// then each re-plan from its cut).
    pub profile: &'a dyn Profile,
    /// With the closed loop: the plan it started from (drawn beside the realised one).
    pub original: Option<&'a dyn Profile>,
    /// The reel as it moved (`motion.csv`), what the model's prediction is
    /// fed; `None`: the commanded `profile`.
    pub executed: Option<&'a dyn Profile>,
    /// The reel's scale: the MCU's steps per metre, and L1 at position 0
    /// (the profile's start, placed by hand, or the home switch's, homed).
    pub reel: AxisScale,
    /// Observation [s].
    pub observe_s: f64,
    /// What was logged.
    pub logged: &'a Logged,
    /// What the capture thread saw.
    pub capture: &'a CaptureReport,
}

/// Fills in the measurement parts of `s`, rewrites `tracking.csv` with the
/// filtered columns and draws `angles.png`.
pub fn finish(inp: &Inputs, s: &mut Summary) -> anyhow::Result<()> {
    let tf = inp.profile.duration_s();
    s.transit_s = tf;
    s.observe_s = inp.observe_s;
    s.reel = reel_check(inp);
    s.camera.frames = inp.capture.frames;
    s.camera.gaps.clone_from(&inp.capture.gaps);
    s.camera.frames_missing = inp.capture.gaps.iter().map(|g| g.1).sum();
    s.camera.frames_shed = inp.capture.shed;
    s.camera.error.clone_from(&inp.capture.error);
    let frames = &inp.logged.frames;
    let rows = filtered_rows(inp, s)?;
    let near = |t: f64| {
        rows.iter()
            .filter(|r| (r.track.t_s - t).abs() < 1.5 / s.camera.sample_rate_hz.max(1.0))
            .min_by(|a, b| (a.track.t_s - t).abs().total_cmp(&(b.track.t_s - t).abs()))
    };
    s.theta_tf_rad = std::array::from_fn(|j| near(tf).and_then(|r| r.filtered[j]));
    let after = |j: usize| {
        rows.iter()
            .filter(|r| (tf..=tf + inp.observe_s).contains(&r.track.t_s))
            .filter_map(|r| r.filtered[j])
            .map(f64::abs)
            .reduce(f64::max)
    };
    s.residual_amplitude_rad = [after(0), after(1)];
    s.truth = truth_comparison(frames, &rows);
    compare_with_model(inp, s, &rows)
}

/// The frames' angles filtered (zero phase), `tracking.csv` rewritten with
/// them, and the camera's found rates; none with too few frames to filter.
fn filtered_rows(inp: &Inputs, s: &mut Summary) -> anyhow::Result<Vec<Row>> {
    let frames = &inp.logged.frames;
    if frames.len() <= 3 * inp.filter.order + 3 {
        return Ok(Vec::new());
    }
    let tracks = frames.iter().map(|r| r.track).collect();
    let (rows, rs) = filter_tracks(tracks, inp.cal, &inp.filter)?;
    s.camera.climber_found_pct = rs.climber_found_pct;
    s.camera.sub_found_pct = rs.sub_found_pct;
    s.camera.sample_rate_hz = rs.sample_rate_hz;
    let mut buf = Vec::new();
    write_tracking_csv(&mut buf, &rows)?;
    inp.dir.replace("tracking.csv", &String::from_utf8_lossy(&buf))?;
    Ok(rows)
}

/// The rig model's run of the same profile against the camera and the
/// truth, and `angles.png` of all of them.
fn compare_with_model(inp: &Inputs, s: &mut Summary, rows: &[Row]) -> anyhow::Result<()> {
    let (tf, frames) = (inp.profile.duration_s(), &inp.logged.frames);
    let traj = simulate(
        inp.model,
        inp.executed.unwrap_or(inp.profile),
        &SimOptions {
            samples: 2001,
            observe_s: inp.observe_s,
            ..SimOptions::default()
        },
    )?;
    let model_at = |t: f64, j: usize| {
        let k = traj
            .samples
            .partition_point(|x| x.t_s < t)
            .clamp(1, traj.samples.len() - 1);
        let (a, b) = (&traj.samples[k - 1], &traj.samples[k]);
        let f = ((t - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
        a.angles[j] + f * (b.angles[j] - a.angles[j])
    };
    let end = tf + inp.observe_s;
    let rms_vs_model = |j: usize| {
        rms(rows
            .iter()
            .filter(|r| (0.0..=end).contains(&r.track.t_s))
            .filter_map(|r| Some(r.filtered[j]? - model_at(r.track.t_s, j))))
    };
    if let Some(t) = s.truth.as_mut() {
        t.rms_truth_minus_model_rad = std::array::from_fn(|j| {
            rms(frames
                .iter()
                .filter(|f| (0.0..=end).contains(&f.track.t_s))
                .filter_map(|f| Some(f.truth?.theta_rad[j] - model_at(f.track.t_s, j))))
            .unwrap_or(f64::NAN)
        });
    }
    let m = Metrics::of(&traj);
    s.model = Some(ModelComparison {
        theta_tf_rad: [m.theta1_tf_rad, m.theta2_tf_rad],
        residual_amplitude_rad: [m.residual_theta1_rad, m.residual_theta2_rad],
        rms_measured_minus_model_rad: [rms_vs_model(0), rms_vs_model(1)],
    });
    plot(inp, rows, &traj)?;
    Ok(())
}

fn reel_check(inp: &Inputs) -> ReelCheck {
    let tf = inp.profile.duration_s();
    let mut out = ReelCheck::default();
    for (t, tel) in &inp.logged.telemetry {
        out.final_l1_m = Some(inp.reel.value(f64::from(tel.position[Axis::Reel])));
        if *t < 0.0 {
            continue;
        }
        let want = inp.reel.steps(inp.profile.at(t.min(tf)).l1_m);
        let err = (f64::from(tel.position[Axis::Reel]) - want).abs();
        out.max_error_steps = Some(out.max_error_steps.map_or(err, |e: f64| e.max(err)));
        out.samples += 1;
    }
    out
}

fn truth_comparison(frames: &[CaptureRow], rows: &[Row]) -> Option<TruthComparison> {
    let pairs: Vec<(&CaptureRow, &Row)> = frames
        .iter()
        .zip(rows)
        .filter(|(f, _)| f.truth.is_some() && f.track.t_s >= 0.0)
        .collect();
    if pairs.is_empty() {
        return None;
    }
    let d = |j: usize, filtered: bool| {
        rms(pairs.iter().filter_map(|(f, r)| {
            let truth = f.truth?.theta_rad[j];
            let v = if filtered { r.filtered[j]? } else { r.raw[j]? };
            Some(v - truth)
        }))
        .unwrap_or(f64::NAN)
    };
    Some(TruthComparison {
        rms_filtered_rad: [d(0, true), d(1, true)],
        rms_raw_rad: [d(0, false), d(1, false)],
        rms_truth_minus_model_rad: [f64::NAN; 2],
        samples: pairs.len(),
    })
}

fn rms(x: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, s) = x.fold((0usize, 0.0), |(n, s), v| (n + 1, s + v * v));
    (n > 0).then(|| (s / n as f64).sqrt())
}

fn plot(inp: &Inputs, rows: &[Row], traj: &crate::simulate::Trajectory) -> anyhow::Result<()> {
    let period = inp.model.orbit_period_s();
    let l = inp.model.l_m;
    // Truth first (beneath, dashed), then the model (dash-dot), the reel
    // from telemetry (L1 only) and the camera on top (solid, angles only,
    // with its gaps), all over the model's span: the transit and the observation.
    let end = inp.profile.duration_s() + inp.observe_s;
    let shown = |t: f64| (0.0..=end).contains(&t);
    let mut series = Vec::new();
    let mut truth = Series {
        label: "simulator truth".into(),
        dash: Some(Dash::Dashed),
        ..Series::default()
    };
    for f in inp.logged.frames.iter().filter(|f| shown(f.track.t_s)) {
        if let Some(t) = f.truth {
            truth.t_orbits.push(f.track.t_s / period);
            truth.l1_over_l.push(t.l1_m / l);
            truth.theta1_deg.push(t.theta_rad[0].to_degrees());
            truth.theta2_deg.push(t.theta_rad[1].to_degrees());
        }
    }
    if !truth.t_orbits.is_empty() {
        series.push(truth);
    }
    series.push(Series::from_trajectory("rig model", traj, l, period).with_dash(Dash::DashDot));
    let mut reel = Series {
        label: "reel (telemetry)".into(),
        dash: Some(Dash::Solid),
        ..Series::default()
    };
    for (t, tel) in inp.logged.telemetry.iter().filter(|x| shown(x.0)) {
        reel.t_orbits.push(t / period);
        reel.l1_over_l
            .push(inp.reel.value(f64::from(tel.position[Axis::Reel])) / l);
        reel.theta1_deg.push(f64::NAN);
        reel.theta2_deg.push(f64::NAN);
    }
    if !reel.t_orbits.is_empty() {
        series.push(reel);
    }
    if let Some(p) = inp.original {
        series.push(Series::l1_of("plan before the re-plans", p, l, period, Dash::Dotted));
    }
    let mut cam = Series {
        label: "camera (zero-phase)".into(),
        dash: Some(Dash::Solid),
        ..Series::default()
    };
    for r in rows.iter().filter(|r| shown(r.track.t_s)) {
        let deg = |v: Option<f64>| v.map_or(f64::NAN, f64::to_degrees);
        cam.t_orbits.push(r.track.t_s / period);
        cam.l1_over_l.push(f64::NAN);
        cam.theta1_deg.push(deg(r.filtered[0]));
        cam.theta2_deg.push(deg(r.filtered[1]));
    }
    if !cam.t_orbits.is_empty() {
        series.push(cam);
    }
    plot_panels(
        &inp.dir.file("angles.png"),
        "measured and predicted librations",
        &series,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_end_sets_the_status_once_and_a_second_abort_keeps_the_first_as_the_reason() {
        let mut s = Summary::started("dry-run");
        assert_eq!(s.status, RunStatus::Running);
        s.end(None);
        assert_eq!(
            (s.status, s.abort.is_none(), s.reason.is_none()),
            (RunStatus::Completed, true, true)
        );

        let operator = AbortReason::Operator {
            emergency: false,
            from: StopSource::Monitor,
        };
        let mut s = Summary::started("run");
        s.end(Some(operator.clone()));
        assert_eq!(s.status, RunStatus::Stopped, "a controlled stop is its own status");
        s.end(Some(AbortReason::Logger {
            detail: "disk full".into(),
        }));
        assert_eq!(s.status, RunStatus::Aborted, "a fault after the stop aborts it");
        assert_eq!(s.abort, Some(operator));
        let reason = s.reason.expect("words");
        assert!(reason.contains("; then ") && reason.contains("disk full"), "{reason}");
    }
}
