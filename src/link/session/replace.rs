//! Closed-loop re-plans of the reel during a stream (spec section 6.2): the
//! daemon's re-planner hands over a [`Replacement`]; the stream sends
//! `ReplaceAfter` at its cut, stops streaming the reel until the MCU answers,
//! and on `Replaced` streams the new profile from the last kept step. A
//! `Refused(TooLate)` leaves the plan running. Either way the re-planner
//! hears whether its profile took.

use firmware_protocol::message::Axis;
use tokio::sync::mpsc;

use super::{Rig, StreamReport, STEP_DT_S};
use crate::link::axes::{check_limits, AxisStream};
use crate::link::scale::AxisScale;
use crate::link::steps::{segments, step_times_from};
use crate::link::{LinkError, MotionLink};
use crate::profile::{Profile, SampledProfile};

/// A re-plan of the rest of the transit.
#[derive(Debug)]
pub struct Replacement {
    /// The cut [s from the transit start]: steps due after it are replaced.
    pub cut_s: f64,
    /// The reel's L1 from the cut (its t = 0) to tf.
    pub profile: SampledProfile,
    /// Told whether the MCU took it (`true`) or not (refused too late, the stream ending).
    pub reply: std::sync::mpsc::Sender<bool>,
}

/// The least time from sending `ReplaceAfter` to its cut [s of MCU time].
///
/// The MCU keeps the steps up to the cut, with their `more` flags, and the
/// new segments go out only when its `Replaced` is back: if that round trip
/// takes longer than the kept steps last, the reel underruns and the run
/// aborts. The MCU refuses a cut under 1 ms ahead; the host wants much more:
/// a re-plan cut closer than this is not sent (its plan runs on). Measured
/// here beside two busy loops: a cut 2 ms ahead underran; the stream's own
/// lateness stays under 10 ms, and a stall of the whole VM reached 100 ms.
pub const MIN_CUT_AHEAD_S: f64 = 0.1;

/// Where re-plans come from; set before streaming with [`Rig::accept_replacements`].
pub type Replacements = mpsc::UnboundedReceiver<Replacement>;

/// A replacement sent to the MCU and not yet answered.
#[derive(Debug)]
pub(super) struct InFlight {
    pub cut_clock: u64,
    /// When `ReplaceAfter` went out [host s].
    pub sent_s: f64,
    pub profile: SampledProfile,
    pub reply: std::sync::mpsc::Sender<bool>,
}

impl<L: MotionLink> Rig<L> {
    /// The next stream takes re-plans of its reel from `rx`.
    pub fn accept_replacements(&mut self, rx: Replacements) {
        self.replacements = Some(rx);
    }
}

/// The reel's step plan for `f` after `Replaced { last_step_clock, position }`:
/// its steps from the cut on, counted from the last kept step. `origin_l1_m`
/// and `origin_steps` are the L1 and the MCU position at the reel plan's start.
pub(super) fn replaced_plan(
    f: &InFlight,
    last_step_clock: u64,
    position: i32,
    origin: (f64, i32),
    report: &StreamReport,
    reel: &mut AxisStream,
    caps: &firmware_protocol::message::AxisCaps,
) -> Result<usize, LinkError> {
    let hz = f64::from(report.clock_hz);
    let (l0, p0) = origin;
    let scale = AxisScale::of(Axis::Reel, caps, l0);
    let tf = f.profile.duration_s();
    let n = |t: f64| scale.steps(f.profile.at(t.clamp(0.0, tf)).l1_m);
    let from = i64::from(position) - i64::from(p0);
    let lag_s = crate::clock::McuHz(hz).secs(f.cut_clock as f64 - last_step_clock as f64);
    // The kept position may be a step off the new profile at the cut (the
    // executed steps follow the old one within a step): that first step then
    // comes at once, and no step may follow the one before it faster than the
    // axis's rate allows (with 10 % to spare for the segments' fit).
    let min_dt = 1.1 / f64::from(caps.max_step_rate_hz.max(1));
    let mut prev = 0.0_f64;
    let times: Vec<(f64, i8)> = step_times_from(n, tf, STEP_DT_S, from)
        .into_iter()
        .map(|(t, d)| {
            prev = (t + lag_s).max(prev + min_dt);
            (prev, d)
        })
        .collect();
    let mut plan = segments(&times, last_step_clock, hz);
    // Positions from the reel plan's start, as the first plan was checked.
    for x in &mut plan.ideal {
        x.1 += from;
    }
    check_limits("reel (re-plan)", &plan, caps, hz)?;
    let count = plan.segments.len();
    reel.replace_after(last_step_clock, &plan);
    Ok(count)
}
