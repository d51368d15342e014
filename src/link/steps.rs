//! Motion to step segments: a position function n(t) [steps] becomes
//! `QueueStep` segments (`interval`, `count`, `add`) on the MCU clock such that
//! the executed position never differs from n(t) by more than one step.
//!
//! Steps are placed where n(t) crosses half-integers (rounding, so the
//! ideal error is at most 1/2 step); a segment is extended while its
//! arithmetic progression of intervals keeps every step within 0.45 of the
//! local step spacing of its ideal time, which adds at most another 1/2 step.

/// One segment, in MCU ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepSegment {
    /// +1 or -1.
    pub dir: i8,
    /// Ticks from the previous step to the first.
    pub interval: u32,
    /// Steps.
    pub count: u16,
    /// Interval change per step.
    pub add: i32,
}

impl StepSegment {
    /// Ticks from the step before the segment to its last step:
    /// `count interval + add count (count - 1) / 2`.
    pub fn duration_ticks(&self) -> i64 {
        let c = i64::from(self.count);
        c * i64::from(self.interval) + i64::from(self.add) * c * (c - 1) / 2
    }
}

/// Segments with the clock of the step before the first (for `ResetStepClock`).
#[derive(Debug, Clone, PartialEq)]
pub struct StepPlan {
    /// MCU clock the first segment counts from.
    pub start_clock: u64,
    /// The segments, in order.
    pub segments: Vec<StepSegment>,
    /// Ideal step times [ticks] and the position after each, for checks.
    pub ideal: Vec<(u64, i64)>,
}

impl StepPlan {
    /// Each segment's last step [MCU ticks], in order: where the MCU's queue
    /// of this plan runs out if that segment is the last one queued.
    pub fn segment_ends(&self) -> impl Iterator<Item = u64> + '_ {
        self.segments.iter().scan(self.start_clock, |t, s| {
            *t = (*t as i64 + s.duration_ticks()) as u64;
            Some(*t)
        })
    }
}

/// Step times of `n(t)` over `[0, duration_s]`, sampled every `dt_s`:
/// `(t [s], +1 | -1)` at each half-integer crossing, in order.
pub fn step_times(n: impl Fn(f64) -> f64, duration_s: f64, dt_s: f64) -> Vec<(f64, i8)> {
    let pos = n(0.0).round() as i64;
    step_times_from(n, duration_s, dt_s, pos)
}

/// As [`step_times`], from an axis at position `pos` at t = 0 (a re-plan
/// taking over from where the kept steps left the axis).
pub fn step_times_from(n: impl Fn(f64) -> f64, duration_s: f64, dt_s: f64, mut pos: i64) -> Vec<(f64, i8)> {
    let steps = (duration_s / dt_s).ceil().max(1.0) as usize;
    let mut out = Vec::new();
    let mut prev = (0.0, n(0.0));
    for k in 1..=steps {
        let t = (k as f64 * dt_s).min(duration_s);
        let v = n(t);
        // Every half-integer between the executed position and v is a step.
        while v > pos as f64 + 0.5 || v < pos as f64 - 0.5 {
            let (dir, level) = if v > pos as f64 + 0.5 {
                (1i8, pos as f64 + 0.5)
            } else {
                (-1i8, pos as f64 - 0.5)
            };
            let frac = ((level - prev.1) / (v - prev.1)).clamp(0.0, 1.0);
            out.push((prev.0 + frac * (t - prev.0), dir));
            pos += i64::from(dir);
        }
        prev = (t, v);
    }
    out
}

/// Groups step times (seconds from `start_clock`) into segments.
pub fn segments(times: &[(f64, i8)], start_clock: u64, clock_hz: f64) -> StepPlan {
    let ticks: Vec<u64> = times
        .iter()
        .map(|&(t, _)| start_clock + crate::clock::McuHz(clock_hz).ticks(t))
        .collect();
    let mut ideal = Vec::with_capacity(times.len());
    let mut pos = 0i64;
    for (k, &(_, d)) in times.iter().enumerate() {
        pos += i64::from(d);
        ideal.push((ticks[k], pos));
    }
    let mut segs = Vec::new();
    let mut last = start_clock;
    let mut j = 0;
    while j < ticks.len() {
        let dir = times[j].1;
        let run = times[j..]
            .iter()
            .take_while(|t| t.1 == dir)
            .count()
            .min(usize::from(u16::MAX));
        // Either continue from the predicted time of the previous step, or
        // first put one step exactly on its ideal time so the progression
        // that follows starts without an offset; take whichever covers more.
        let from_last = longest(&ticks, j, run, last);
        let realigned = if run > 1 && from_last.1 < run {
            Some(longest(&ticks, j + 1, run - 1, ticks[j]))
        } else {
            None
        };
        let (good, (interval, add, end)) = match realigned {
            Some((fit_b, m)) if m + 1 > 2 * from_last.1 => {
                let single = ticks[j].saturating_sub(last).max(1);
                segs.push(StepSegment {
                    dir,
                    interval: single.min(u64::from(u32::MAX)) as u32,
                    count: 1,
                    add: 0,
                });
                j += 1;
                (m, fit_b)
            }
            _ => (from_last.1, from_last.0),
        };
        segs.push(StepSegment {
            dir,
            interval: interval.min(u64::from(u32::MAX)) as u32,
            count: good as u16,
            add: add as i32,
        });
        last = end;
        j += good;
    }
    StepPlan {
        start_clock,
        segments: segs,
        ideal,
    }
}

/// The longest run of at most `run` steps from `j` that one segment can cover
/// starting at `last`, and its fit.
fn longest(ticks: &[u64], j: usize, run: usize, last: u64) -> ((u64, i64, u64), usize) {
    let single = (
        ticks[j].saturating_sub(last).max(1),
        0,
        last + ticks[j].saturating_sub(last).max(1),
    );
    let mut good = (single, 1);
    let mut m = 2;
    while m <= run {
        match fit(ticks, j, m, last) {
            Some(f) => good = (f, m),
            None => break,
        }
        m *= 2;
    }
    let mut bad = m.min(run + 1);
    while bad - good.1 > 1 {
        let mid = (good.1 + bad) / 2;
        match fit(ticks, j, mid, last) {
            Some(f) => good = (f, mid),
            None => bad = mid,
        }
    }
    good
}

/// Interval and add of a progression from `last` through `ticks[j]` and
/// `ticks[j + m - 1]`, if all `m` predicted steps are within 0.45 of the local
/// step spacing of their ideal times; also returns the last predicted time.
fn fit(ticks: &[u64], j: usize, m: usize, last: u64) -> Option<(u64, i64, u64)> {
    fit_endpoints(ticks, j, m, last).or_else(|| fit_least_squares(ticks, j, m, last))
}

/// Progression through the first and the last step exactly.
fn fit_endpoints(ticks: &[u64], j: usize, m: usize, last: u64) -> Option<(u64, i64, u64)> {
    let interval = ticks[j].checked_sub(last)?.max(1);
    let add = if m < 2 {
        0
    } else {
        let span = ticks[j + m - 1] as i64 - last as i64 - (m as i64) * interval as i64;
        (2.0 * span as f64 / (m as f64 * (m as f64 - 1.0))).round() as i64
    };
    check(ticks, j, m, last, interval, add)
}

/// Progression fitted to all steps by least squares.
fn fit_least_squares(ticks: &[u64], j: usize, m: usize, last: u64) -> Option<(u64, i64, u64)> {
    // Least squares for t_i - last = i I + add i (i - 1) / 2, i = 1..=m.
    let (mut s11, mut s12, mut s22, mut r1, mut r2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 1..=m {
        let (x1, x2) = (i as f64, (i * (i - 1)) as f64 / 2.0);
        let y = ticks[j + i - 1] as f64 - last as f64;
        s11 += x1 * x1;
        s12 += x1 * x2;
        s22 += x2 * x2;
        r1 += x1 * y;
        r2 += x2 * y;
    }
    let det = s11 * s22 - s12 * s12;
    let (interval, add) = if m < 3 || det.abs() < 1e-9 {
        let i0 = (ticks[j] as f64 - last as f64).max(1.0);
        let add = if m == 2 {
            (ticks[j + 1] as f64 - ticks[j] as f64) - i0
        } else {
            0.0
        };
        (i0.round(), add.round())
    } else {
        (
            ((s22 * r1 - s12 * r2) / det).round(),
            ((s11 * r2 - s12 * r1) / det).round(),
        )
    };
    if interval < 1.0 {
        return None;
    }
    check(ticks, j, m, last, interval as u64, add as i64)
}

/// The progression's step times, if each is within 0.45 of the local spacing of its ideal time.
fn check(ticks: &[u64], j: usize, m: usize, last: u64, interval: u64, add: i64) -> Option<(u64, i64, u64)> {
    let mut t = last as i64;
    let mut step = interval as i64;
    for i in 0..m {
        if step <= 0 {
            return None;
        }
        t += step;
        step += add;
        let k = j + i;
        let before = if k > 0 { ticks[k] - ticks[k - 1] } else { interval };
        let after = ticks.get(k + 1).map_or(before, |n| n - ticks[k]);
        let spacing = before.min(after).max(1) as f64;
        if ((t - ticks[k] as i64).abs() as f64) > 0.45 * spacing {
            return None;
        }
    }
    Some((interval, add, t as u64))
}

/// Replays segments as the firmware does: `(clock, position after)` per step.
pub fn execute(plan: &StepPlan) -> Vec<(u64, i64)> {
    let mut out = Vec::new();
    let (mut t, mut pos) = (plan.start_clock, 0i64);
    for s in &plan.segments {
        let mut interval = i64::from(s.interval);
        for _ in 0..s.count {
            t = (t as i64 + interval) as u64;
            pos += i64::from(s.dir);
            out.push((t, pos));
            interval += i64::from(s.add);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Largest |executed - n(t)| over the executed steps (before and after each) and a fine grid.
    fn worst_error(n: &dyn Fn(f64) -> f64, plan: &StepPlan, hz: f64, duration_s: f64) -> f64 {
        let exec = execute(plan);
        let at = |tick: u64| n((tick - plan.start_clock) as f64 / hz);
        let mut worst: f64 = 0.0;
        let mut prev_pos = 0i64;
        for &(tick, pos) in &exec {
            worst = worst
                .max((prev_pos as f64 - at(tick)).abs())
                .max((pos as f64 - at(tick)).abs());
            prev_pos = pos;
        }
        let mut k = 0;
        for i in 0..=20_000 {
            let t = duration_s * f64::from(i) / 20_000.0;
            let tick = plan.start_clock + (t * hz) as u64;
            while k < exec.len() && exec[k].0 <= tick {
                k += 1;
            }
            let pos = if k == 0 { 0 } else { exec[k - 1].1 };
            worst = worst.max((pos as f64 - n(t)).abs());
        }
        worst
    }

    #[test]
    fn smooth_profile_stays_within_one_step_with_few_segments() {
        // A rest-to-rest cubic of 12800 steps in 6 s (0.32 m at 40000 steps/m).
        let n = |t: f64| {
            let s = (t / 6.0).clamp(0.0, 1.0);
            12_800.0 * (3.0 * s * s - 2.0 * s * s * s)
        };
        let hz = 1e6;
        let plan = segments(&step_times(n, 6.0, 1e-4), 1_000_000, hz);
        assert_eq!(execute(&plan).last().map(|e| e.1), Some(12_800));
        let worst = worst_error(&n, &plan, hz, 6.0);
        assert!(worst <= 1.0, "worst deviation {worst} steps");
        assert!(
            plan.segments.len() < 1000,
            "{} segments for 12800 steps",
            plan.segments.len()
        );
    }

    #[test]
    fn reversals_and_ramps_stay_within_one_step() {
        let n = |t: f64| 300.0 * (2.0 * t).sin() + 50.0 * t * t;
        let hz = 1e6;
        let plan = segments(&step_times(n, 4.0, 1e-4), 0, hz);
        assert!(plan.segments.iter().any(|s| s.dir < 0) && plan.segments.iter().any(|s| s.dir > 0));
        let worst = worst_error(&n, &plan, hz, 4.0);
        assert!(worst <= 1.0, "worst deviation {worst} steps");
    }

    #[test]
    fn constant_rate_is_one_segment() {
        let n = |t: f64| 1000.0 * t;
        let plan = segments(&step_times(n, 2.0, 1e-4), 0, 1e6);
        assert!(
            plan.segments.len() <= 3,
            "{:?}",
            &plan.segments[..plan.segments.len().min(4)]
        );
        assert_eq!(execute(&plan).len(), 2000);
    }
}
