//! A track's motion between frames: its state, the constant-velocity
//! prediction of where it is next, and the states shared with the threads
//! that decode frames ahead of the tracker ([`Lookahead`]).

use std::sync::{Arc, Mutex};

use opencv::core::Rect;

use super::detect::{roi_around, Blob};

/// A marker's (or the fiducial's) track state: where it was seen, and its image velocity.
#[derive(Debug, Clone, Copy)]
pub(super) struct State {
    /// When it was seen [s].
    pub t_s: f64,
    /// Where [px] and how fast [px/s] in the image.
    pub u: f64,
    pub v: f64,
    pub du: f64,
    pub dv: f64,
    /// Its area [px].
    pub area: f64,
}

/// The tracker's latest track states (markers and a fixed camera's
/// fiducial), shared with the threads that ready frames ahead of it: they
/// decode each frame's predicted regions ([`Pixels::prefetch`]) while the
/// tracker works on the frames before, so on two cores decoding and tracking
/// overlap. Only speed depends on it: the tracker serves its own regions from
/// what was prefetched where that holds them, and decodes the rest.
#[derive(Debug, Clone, Default)]
pub struct Lookahead(Arc<Mutex<(Vec<State>, i32)>>);

impl Lookahead {
    /// Nothing tracked yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The regions to decode of a frame taken at `t_s`: around each state's
    /// prediction, twice the tracker's search window (the states may be a
    /// few frames old).
    pub fn rects_at(&self, t_s: f64) -> Vec<Rect> {
        let Ok(g) = self.0.lock() else { return Vec::new() };
        let (states, half) = &*g;
        states
            .iter()
            .map(|s| {
                let (u, v) = predict(s, t_s);
                roi_around(u, v, 2 * half)
            })
            .collect()
    }

    pub(super) fn publish(&self, states: Vec<State>, half_px: i32) {
        if let Ok(mut g) = self.0.lock() {
            *g = (states, half_px);
        }
    }
}

/// How far from its prediction a blob found is a jump, not motion [px].
const JUMP_PX: f64 = 75.0;

/// The track state of a blob `b` seen at `t_s`, its image velocity from the last state.
pub(super) fn moved(last: Option<State>, b: Blob, t_s: f64) -> State {
    // Found far from where it was going (re-acquired after a jump): no
    // velocity from the jump, or the next prediction would miss as far.
    let jumped = last.is_some_and(|s| {
        let (pu, pv) = predict(&s, t_s);
        (b.u_px - pu).hypot(b.v_px - pv) > JUMP_PX
    });
    let (du, dv) = last.filter(|_| !jumped).map_or((0.0, 0.0), |s| {
        let dt = t_s - s.t_s;
        if dt > 0.0 {
            ((b.u_px - s.u) / dt, (b.v_px - s.v) / dt)
        } else {
            (0.0, 0.0)
        }
    });
    State {
        t_s,
        u: b.u_px,
        v: b.v_px,
        du,
        dv,
        area: b.area_px,
    }
}

/// Where `s` is expected at `t_s` (extrapolated half a second at most) [px].
pub(super) fn predict(s: &State, t_s: f64) -> (f64, f64) {
    let dt = (t_s - s.t_s).clamp(0.0, 0.5);
    (s.u + s.du * dt, s.v + s.dv * dt)
}
