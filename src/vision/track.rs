//! Two-marker tracking: region-of-interest search around each marker's
//! predicted position, full-frame fallback, gating by position and size,
//! identity by the chain geometry, and honest gaps.

use opencv::calib3d;
use opencv::core::{self, Mat, Point2d, Vector};
use opencv::prelude::*;

use nalgebra::Matrix3;

use super::calibration::{angles, apply, theta1, Calibration, Markers};
use super::detect::{roi_around, Blob, Detector};

/// One marker in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Centroid in the recorded (distorted) image [px].
    pub u_px: f64,
    /// Centroid row [px].
    pub v_px: f64,
    /// Table position [m] (undistorted, through the homography).
    pub x_m: f64,
    /// Table position [m].
    pub y_m: f64,
    /// Blob area [px].
    pub area_px: f64,
}

/// The tracking result of one frame; `None` means not found (never invented).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTrack {
    /// Frame time [s].
    pub t_s: f64,
    /// Frame number.
    pub frame: u64,
    /// The climber marker.
    pub climber: Option<Observation>,
    /// The subsatellite marker.
    pub sub: Option<Observation>,
    /// The table angle ψ the frame was mapped at [rad] (a fixed camera; `None`
    /// for a co-rotating one, or when no telemetry or fiducial gave it).
    pub psi_rad: Option<f64>,
}

impl FrameTrack {
    /// Raw th1, th2 [rad]: th1 whenever the climber was found (it needs only
    /// the climber and the reel), th2 when both markers were.
    pub fn angles(&self, reel_m: [f64; 2]) -> [Option<f64>; 2] {
        let Some(c) = self.climber.filter(|c| c.x_m.is_finite()) else {
            return [None, None];
        };
        let th2 = self.sub.map(|s| angles(reel_m, [c.x_m, c.y_m], [s.x_m, s.y_m]).1);
        [Some(theta1(reel_m, [c.x_m, c.y_m])), th2.filter(|t| t.is_finite())]
    }
}

#[derive(Debug, Clone, Copy)]
struct State {
    t_s: f64,
    u: f64,
    v: f64,
    du: f64,
    dv: f64,
    area: f64,
}

/// Tracks the climber and subsatellite markers through a recording.
#[derive(Debug)]
pub struct Tracker {
    cal: Calibration,
    detector: Detector,
    camera: Option<(Mat, Mat)>,
    tether_m: Option<f64>,
    state: [Option<State>; 2],
    /// Undistorted pixel to table, for the frame being tracked.
    map: Option<Matrix3<f64>>,
    /// A fixed camera's fiducial finder and the last table angle it gave.
    fiducial: Option<(Detector, Option<f64>)>,
    /// Half-size of the search window around a prediction [px].
    pub roi_half_px: i32,
    /// Largest distance from the prediction accepted [px].
    pub gate_px: f64,
}

impl Tracker {
    /// A tracker for `cal`; `tether_m` (the total tether length, if known)
    /// helps pick the two markers among distractors when (re)acquiring.
    pub fn new(cal: &Calibration, tether_m: Option<f64>) -> opencv::Result<Self> {
        let c = &cal.camera;
        let camera = match (c.fx, c.fy, c.cx, c.cy) {
            (Some(fx), Some(fy), Some(cx), Some(cy)) => {
                let k = Mat::from_slice_2d(&[[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])?;
                let d = Mat::from_slice(&c.dist)?.try_clone()?;
                Some((k, d))
            }
            _ => None,
        };
        let fiducial = match cal.fixed.as_ref().and_then(|f| f.fiducial.as_ref()) {
            Some(f) => Some((
                Detector::for_hue(&Markers {
                    hsv_ranges: f.hsv_ranges.clone(),
                    area_px: f.area_px,
                })?,
                None,
            )),
            None => None,
        };
        Ok(Self {
            cal: cal.clone(),
            detector: Detector::new(&cal.markers)?,
            camera,
            tether_m,
            state: [None, None],
            map: cal.pixel_to_table_map(None),
            fiducial,
            roi_half_px: 40,
            gate_px: 25.0,
        })
    }

    /// Table position [m] of a recorded (distorted) pixel, through the map
    /// of the frame being tracked (NaN for a fixed camera without a table angle).
    pub fn to_table(&self, u_px: f64, v_px: f64) -> opencv::Result<[f64; 2]> {
        let (u, v) = self.undistort(u_px, v_px)?;
        Ok(apply(self.map.as_ref(), u, v))
    }

    /// The undistorted pixel of a recorded one.
    fn undistort(&self, u_px: f64, v_px: f64) -> opencv::Result<(f64, f64)> {
        Ok(match &self.camera {
            Some((k, d)) => {
                let src: Vector<Point2d> = Vector::from_iter([Point2d::new(u_px, v_px)]);
                let mut dst: Vector<Point2d> = Vector::new();
                calib3d::undistort_points(&src, &mut dst, k, d, &core::no_array(), k)?;
                let p = dst.get(0)?;
                (p.x, p.y)
            }
            None => (u_px, v_px),
        })
    }

    /// Tracks one BGR frame of a co-rotating camera, or of a fixed one whose
    /// fiducial gives the table angle.
    pub fn track(&mut self, bgr: &Mat, t_s: f64, frame: u64) -> opencv::Result<FrameTrack> {
        self.track_at(bgr, t_s, frame, None)
    }

    /// Tracks one BGR frame; `shaft_rad`, the main shaft's angle at the
    /// frame's time (telemetry), places a fixed camera's table. Without it a
    /// fixed camera's fiducial does; a co-rotating camera needs neither.
    pub fn track_at(&mut self, bgr: &Mat, t_s: f64, frame: u64, shaft_rad: Option<f64>) -> opencv::Result<FrameTrack> {
        let psi = match &self.cal.fixed {
            None => None,
            Some(f) => match shaft_rad {
                Some(a) => Some(f.psi_rad(a)),
                None => self.psi_from_fiducial(bgr)?,
            },
        };
        if self.cal.fixed.is_some() {
            self.map = self.cal.pixel_to_table_map(psi);
        }
        let mut t = self.track_mapped(bgr, t_s, frame)?;
        t.psi_rad = psi;
        Ok(t)
    }

    /// The table angle from the fiducial's blob (the largest one), near the last.
    fn psi_from_fiducial(&mut self, bgr: &Mat) -> opencv::Result<Option<f64>> {
        let (Some(f), Some(k)) = (self.cal.fixed.as_ref(), self.cal.camera_matrix()) else {
            return Ok(None);
        };
        let Some(fid) = &f.fiducial else { return Ok(None) };
        let Some((det, last)) = &mut self.fiducial else {
            return Ok(None);
        };
        let last = *last;
        let blobs = det.detect(bgr, None)?;
        let Some(b) = blobs.iter().max_by(|a, b| a.area_px.total_cmp(&b.area_px)) else {
            return Ok(None);
        };
        let (u, v) = self.undistort(b.u_px, b.v_px)?;
        let (psi, miss_px) = f.psi_from_point(&k, fid.table_m, u, v, last);
        // The fiducial sweeps a circle: a blob a few pixels off it is not the fiducial.
        let psi = (miss_px < 3.0).then_some(psi);
        if let Some((_, last)) = &mut self.fiducial {
            *last = psi;
        }
        Ok(psi)
    }

    fn track_mapped(&mut self, bgr: &Mat, t_s: f64, frame: u64) -> opencv::Result<FrameTrack> {
        let chosen = self.choose(bgr, t_s)?;
        let mut obs = [None, None];
        for (i, c) in chosen.into_iter().enumerate() {
            obs[i] = self.update(i, c, t_s)?;
        }
        Ok(FrameTrack {
            t_s,
            frame,
            climber: obs[0],
            sub: obs[1],
            psi_rad: None,
        })
    }

    /// Each marker's blob: searched near its prediction, then in the whole
    /// frame for one lost (re-acquired only if the chain agrees with the
    /// other marker still tracked), never one blob for both.
    fn choose(&mut self, bgr: &Mat, t_s: f64) -> opencv::Result<[Option<Blob>; 2]> {
        let mut chosen: [Option<Blob>; 2] = [None, None];
        for (slot, state) in chosen.iter_mut().zip(self.state) {
            if let Some(s) = state {
                let (pu, pv) = predict(&s, t_s);
                let blobs = self.detector.detect(bgr, Some(roi_around(pu, pv, self.roi_half_px)))?;
                *slot = best(&blobs, pu, pv, s.area, self.gate_px);
            }
        }
        if chosen.iter().any(Option::is_none) {
            let blobs = self.detector.detect(bgr, None)?;
            if self.state.iter().all(Option::is_none)
                || chosen.iter().all(Option::is_none) && self.state.iter().any(Option::is_none)
            {
                chosen = self.acquire(&blobs)?;
            } else {
                let pair = self.acquire(&blobs)?;
                for i in 0..2 {
                    if chosen[i].is_some() {
                        continue;
                    }
                    if let Some(s) = self.state[i] {
                        let (pu, pv) = predict(&s, t_s);
                        chosen[i] = best(&blobs, pu, pv, s.area, 3.0 * self.gate_px);
                    } else if let (Some(mine), Some(other), Some(tracked)) = (pair[i], pair[1 - i], chosen[1 - i]) {
                        // Re-acquire one marker only if the chain agrees with the one still tracked.
                        if (other.u_px - tracked.u_px).hypot(other.v_px - tracked.v_px) < 2.0 {
                            chosen[i] = Some(mine);
                        }
                    }
                }
            }
        }
        // One blob can never be both markers: keep it for the nearer prediction.
        if let (Some(a), Some(b)) = (chosen[0], chosen[1]) {
            if (a.u_px - b.u_px).hypot(a.v_px - b.v_px) < 1.0 {
                chosen[1] = None;
            }
        }
        Ok(chosen)
    }

    /// Marker `i`'s observation from its blob, and its track state (position,
    /// image velocity); a marker lost for half a second forgets its velocity
    /// so the search re-centres.
    fn update(&mut self, i: usize, chosen: Option<Blob>, t_s: f64) -> opencv::Result<Option<Observation>> {
        let Some(b) = chosen else {
            if self.state[i].is_some_and(|s| t_s - s.t_s > 0.5) {
                self.state[i] = None;
            }
            return Ok(None);
        };
        let [x, y] = self.to_table(b.u_px, b.v_px)?;
        let (du, dv) = self.state[i].map_or((0.0, 0.0), |s| {
            let dt = t_s - s.t_s;
            if dt > 0.0 {
                ((b.u_px - s.u) / dt, (b.v_px - s.v) / dt)
            } else {
                (0.0, 0.0)
            }
        });
        self.state[i] = Some(State {
            t_s,
            u: b.u_px,
            v: b.v_px,
            du,
            dv,
            area: b.area_px,
        });
        Ok(Some(Observation {
            u_px: b.u_px,
            v_px: b.v_px,
            x_m: x,
            y_m: y,
            area_px: b.area_px,
        }))
    }

    /// Picks climber and subsatellite among full-frame blobs: the pair whose
    /// chain reel -> climber -> subsatellite best matches the tether length
    /// (or, without it, the two largest), climber nearer the reel.
    fn acquire(&self, blobs: &[Blob]) -> opencv::Result<[Option<Blob>; 2]> {
        let reel = self.cal.table.reel_m;
        let pos: Vec<[f64; 2]> = blobs
            .iter()
            .map(|b| self.to_table(b.u_px, b.v_px))
            .collect::<opencv::Result<_>>()?;
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let mut best_pair: Option<(f64, usize, usize)> = None;
        for i in 0..blobs.len() {
            for j in 0..blobs.len() {
                if i == j || dist(reel, pos[i]) >= dist(reel, pos[j]) {
                    continue;
                }
                let score = match self.tether_m {
                    Some(l) => (dist(reel, pos[i]) + dist(pos[i], pos[j]) - l).abs() / l,
                    None => -(blobs[i].area_px + blobs[j].area_px),
                };
                if best_pair.is_none_or(|b| score < b.0) {
                    best_pair = Some((score, i, j));
                }
            }
        }
        Ok(match best_pair {
            Some((score, i, j)) if self.tether_m.is_none() || score < 0.1 => [Some(blobs[i]), Some(blobs[j])],
            _ => [None, None],
        })
    }
}

fn predict(s: &State, t_s: f64) -> (f64, f64) {
    let dt = (t_s - s.t_s).clamp(0.0, 0.5);
    (s.u + s.du * dt, s.v + s.dv * dt)
}

/// The blob nearest the prediction within the gate and of a similar size.
fn best(blobs: &[Blob], pu: f64, pv: f64, area: f64, gate: f64) -> Option<Blob> {
    blobs
        .iter()
        .filter(|b| b.area_px > 0.4 * area && b.area_px < 2.5 * area)
        .map(|b| ((b.u_px - pu).hypot(b.v_px - pv), *b))
        .filter(|(d, _)| *d <= gate)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, b)| b)
}
