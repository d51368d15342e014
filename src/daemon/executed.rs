//! Reading the executed motion back (`motion.csv`, written by
//! [`super::motion_record`]): every step of every axis, its MCU clock and
//! the position after it, and from them the reel's L1(t) on the run's time
//! axis. The same replay as the README's few lines of Python.

use std::path::Path;

use firmware_protocol::message::{Axis, PerAxis};
use serde::Deserialize;

use crate::link::scale::AxisScale;
use crate::profile::SampledProfile;

/// The knot spacing of an executed L1(t) that a simulation integrates [s].
/// Each knot is a kink of the profile's third derivative, so the
/// integrator steps at every one: at 1 ms knots `identify` took 30 times
/// as long as on the commanded profile. 10 ms still resolves the closed
/// loop's changes of speed (within 40 ms), and between knots the spline
/// stays within a step of the record (tested).
pub const INTEGRATION_KNOTS_S: f64 = 0.01;

/// The steps of a run, per axis, as the MCU executed them.
#[derive(Debug, Clone)]
pub struct Executed {
    /// MCU clock at run time 0 (the transit start) [ticks].
    pub origin_clock: u64,
    /// The MCU clock's rate [Hz].
    pub clock_hz: f64,
    /// Per axis: `(clock, position)` after each step, and where the file
    /// states a position; `None` where it is unknown (homing, after a halt
    /// until the next telemetry sample).
    pub steps: PerAxis<Vec<(u64, Option<i32>)>>,
    /// Per axis: steps per unit and the value at position 0 (`scale` rows).
    pub scale: PerAxis<Option<AxisScale>>,
}

/// A `motion.csv` that cannot be replayed.
#[derive(Debug, thiserror::Error)]
#[error("{path}:{line}: {detail}")]
pub struct ExecutedError {
    /// The file.
    pub path: String,
    /// Its line (1: the header).
    pub line: usize,
    /// What is wrong.
    pub detail: String,
}

/// One row as read (the columns of `csv_rows::run::MotionRow`).
#[derive(Debug, Deserialize)]
struct Row {
    event: String,
    axis: Option<String>,
    clock: Option<u64>,
    dir: Option<String>,
    interval: Option<u32>,
    count: Option<u16>,
    add: Option<i32>,
    position: Option<i32>,
    clock_hz: Option<u32>,
    steps_per_unit: Option<f64>,
    value_at_zero: Option<f64>,
}

/// One axis while the file is replayed.
#[derive(Debug, Default)]
struct AxisState {
    /// The clock of its last step, the base of the next segment.
    step_clock: Option<u64>,
    /// The position after its last step, if known. While it is not,
    /// `pending` holds the steps since, relative to where it was then
    /// (`rel` after the last), until the MCU states a position.
    position: Option<i32>,
    pending: Vec<(u64, i32)>,
    rel: i32,
    /// A halt cancelled an unknown part of its queue.
    halted: bool,
}

impl Executed {
    /// Replays `path`.
    pub fn read(path: &Path) -> Result<Self, ExecutedError> {
        let name = path.display().to_string();
        let err = |line: usize, detail: String| ExecutedError {
            path: name.clone(),
            line,
            detail,
        };
        let mut rd = csv::Reader::from_path(path).map_err(|e| err(0, e.to_string()))?;
        let mut out = Self {
            origin_clock: 0,
            clock_hz: f64::NAN,
            steps: PerAxis::default(),
            scale: PerAxis::default(),
        };
        let mut state: PerAxis<AxisState> = PerAxis::default();
        for (k, rec) in rd.deserialize::<Row>().enumerate() {
            let line = k + 2;
            let r = rec.map_err(|e| err(line, e.to_string()))?;
            out.apply(&r, &mut state).map_err(|d| err(line, d))?;
        }
        for axis in Axis::ALL {
            out.flush_unknown(axis, &mut state[axis]);
        }
        if !out.clock_hz.is_finite() {
            return Err(err(0, "no `origin` row: the run never placed its plan".into()));
        }
        Ok(out)
    }

    /// The position of `axis` at MCU `clock` (after every step at or before it).
    pub fn position_at(&self, axis: Axis, clock: u64) -> Option<i32> {
        let s = &self.steps[axis];
        let i = s.partition_point(|&(c, _)| c <= clock);
        s.get(i.checked_sub(1)?)?.1
    }

    /// Run time of MCU `clock` [s from the transit start].
    pub fn run_time_s(&self, clock: u64) -> f64 {
        crate::clock::run_s(clock as f64, self.origin_clock as f64, self.clock_hz)
    }

    /// The reel's L1(t) from `from_s` to `to_s` [run time], every `dt_s`, the
    /// position between steps interpolated linearly (the climber moves on
    /// between steps; a stepper's staircase would give infinite speeds).
    pub fn reel_profile(&self, from_s: f64, to_s: f64, dt_s: f64) -> Option<SampledProfile> {
        let scale = self.scale[Axis::Reel]?;
        let steps: Vec<(f64, f64)> = self.steps[Axis::Reel]
            .iter()
            .filter_map(|&(c, p)| Some((self.run_time_s(c), f64::from(p?))))
            .collect();
        if steps.is_empty() {
            return None;
        }
        let n = ((to_s - from_s) / dt_s).ceil() as usize + 1;
        let mut j = 0;
        let mut t = Vec::with_capacity(n);
        let mut l1 = Vec::with_capacity(n);
        for i in 0..n {
            let ti = from_s + i as f64 * dt_s;
            while j + 1 < steps.len() && steps[j + 1].0 <= ti {
                j += 1;
            }
            let p = match (steps.get(j), steps.get(j + 1)) {
                (Some(&(t0, p0)), Some(&(t1, p1))) if ti > t0 && t1 > t0 => p0 + (p1 - p0) * (ti - t0) / (t1 - t0),
                (Some(&(_, p0)), _) => p0,
                _ => return None,
            };
            t.push(ti - from_s);
            l1.push(scale.value(p));
        }
        Some(SampledProfile::from_knots(t, l1, None, None))
    }

    fn apply(&mut self, r: &Row, state: &mut PerAxis<AxisState>) -> Result<(), String> {
        let need = |v: Option<u64>, what: &str| v.ok_or_else(|| format!("`{}` without its `{what}`", r.event));
        match r.event.as_str() {
            "origin" => {
                self.origin_clock = need(r.clock, "clock")?;
                self.clock_hz = f64::from(r.clock_hz.ok_or("`origin` without its `clock_hz`")?);
                return Ok(());
            }
            // Every queue is emptied: no step after the shutdown's clock.
            "shutdown" | "emergency_stop" => {
                for axis in Axis::ALL {
                    match r.clock {
                        Some(c) => self.cut(axis, &mut state[axis], c),
                        None => state[axis].halted = true,
                    }
                    state[axis].step_clock = None;
                }
                return Ok(());
            }
            // Nothing of a refused command ran.
            "refused" => return Ok(()),
            _ => {}
        }
        let axis = axis_of(
            r.axis
                .as_deref()
                .ok_or_else(|| format!("`{}` without its `axis`", r.event))?,
        )?;
        let st = &mut state[axis];
        match r.event.as_str() {
            "scale" => {
                self.scale[axis] = r
                    .steps_per_unit
                    .zip(r.value_at_zero)
                    .map(|(spu, zero)| AxisScale::recorded(spu, zero))
            }
            "position" => {
                let c = need(r.clock, "clock")?;
                let p = r.position.ok_or("`position` without its `position`")?;
                if std::mem::take(&mut st.halted) {
                    self.halted_at(axis, st, c, p);
                }
                self.anchor(axis, st, c, p);
            }
            "homed" => {
                let c = need(r.clock, "clock")?;
                match r.position {
                    Some(p) => self.anchor(axis, st, c, p),
                    None => self.unknown(axis, st, c),
                }
            }
            "reset_step_clock" => st.step_clock = Some(need(r.clock, "clock")?),
            "segment" => self.segment(axis, st, r)?,
            // The cut is made where the MCU reports it (`replaced`); a refused one made none.
            "replace_after" => {}
            "replaced" => {
                let c = need(r.clock, "clock")?;
                self.cut(axis, st, c);
                self.anchor(axis, st, c, r.position.ok_or("`replaced` without its `position`")?);
                st.step_clock = Some(c);
            }
            // Where it stopped is known at the next `position`.
            "halt" => {
                st.halted = true;
                st.step_clock = None;
            }
            "home" => {
                let c = self.steps[axis].last().map_or(0, |s| s.0 + 1);
                self.unknown(axis, st, c);
                st.step_clock = None;
            }
            other => return Err(format!("unknown event `{other}`")),
        }
        Ok(())
    }

    fn segment(&mut self, axis: Axis, st: &mut AxisState, r: &Row) -> Result<(), String> {
        let (Some(interval), Some(count), Some(add)) = (r.interval, r.count, r.add) else {
            return Err("`segment` without its `interval`, `count` and `add`".into());
        };
        let sign = match r.dir.as_deref() {
            Some("forward") => 1,
            Some("backward") => -1,
            d => return Err(format!("`dir` {d:?}: expected `forward` or `backward`")),
        };
        let mut clock = st.step_clock.ok_or("a segment before its axis's step clock")?;
        let mut step = i64::from(interval);
        for _ in 0..count {
            clock = (clock as i64 + step) as u64;
            step += i64::from(add);
            match &mut st.position {
                Some(p) => {
                    *p += sign;
                    self.steps[axis].push((clock, Some(*p)));
                }
                None => {
                    st.rel += sign;
                    st.pending.push((clock, st.rel));
                }
            }
        }
        st.step_clock = Some(clock);
        Ok(())
    }

    /// From `clock` on the position of `axis` is unknown (a homing, or one
    /// that ended off its switch) until the MCU states one.
    fn unknown(&mut self, axis: Axis, st: &mut AxisState, clock: u64) {
        self.flush_unknown(axis, st);
        self.steps[axis].push((clock, None));
        st.position = None;
        st.rel = 0;
    }

    /// The MCU stated `axis` at `p` at `clock`: the steps since its position
    /// was last known are placed from there.
    fn anchor(&mut self, axis: Axis, st: &mut AxisState, clock: u64, p: i32) {
        if st.position.is_none() {
            let rel_at = st.pending.iter().rev().find(|s| s.0 <= clock).map_or(0, |s| s.1);
            let offset = p - rel_at;
            let pending = std::mem::take(&mut st.pending);
            let (before, after): (Vec<_>, Vec<_>) = pending.into_iter().partition(|s| s.0 <= clock);
            let s = &mut self.steps[axis];
            s.extend(before.into_iter().map(|(c, r)| (c, Some(r + offset))));
            s.push((clock, Some(p)));
            s.extend(after.into_iter().map(|(c, r)| (c, Some(r + offset))));
            st.position = Some(st.rel + offset);
            st.rel = 0;
        }
    }

    /// After a halt: the steps the MCU had cancelled before `clock` are those
    /// after the last one that leaves the axis at `p`, its stated position.
    fn halted_at(&mut self, axis: Axis, st: &mut AxisState, clock: u64, p: i32) {
        self.cut(axis, st, clock);
        if st.position.is_some() {
            let s = &mut self.steps[axis];
            while s.last().is_some_and(|l| l.1.is_some_and(|q| q != p)) {
                s.pop();
            }
            s.push((clock, Some(p)));
            st.position = Some(p);
        }
    }

    /// Steps still relative at the end (or at a new unknown): unknown.
    fn flush_unknown(&mut self, axis: Axis, st: &mut AxisState) {
        let s = &mut self.steps[axis];
        s.extend(st.pending.drain(..).map(|(c, _)| (c, None)));
    }

    /// Drops the steps of `axis` after `clock` (a cut, a shutdown, a halt).
    fn cut(&mut self, axis: Axis, st: &mut AxisState, clock: u64) {
        let s = &mut self.steps[axis];
        while s.last().is_some_and(|&(c, _)| c > clock) {
            s.pop();
        }
        st.pending.retain(|p| p.0 <= clock);
        st.rel = st.pending.last().map_or(0, |p| p.1);
        if st.position.is_some() {
            st.position = s.last().and_then(|p| p.1);
        }
    }
}

fn axis_of(name: &str) -> Result<Axis, String> {
    match name {
        "reel" => Ok(Axis::Reel),
        "main_shaft" => Ok(Axis::MainShaft),
        "slider" => Ok(Axis::Slider),
        other => Err(format!("`axis` {other:?}: expected reel, main_shaft or slider")),
    }
}

#[cfg(test)]
#[path = "executed_tests.rs"]
mod tests;
