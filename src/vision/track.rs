//! Two-marker tracking: region-of-interest search around each marker's
//! predicted position, full-frame fallback, gating by position and size,
//! identity by the chain geometry, and honest gaps.

use opencv::calib3d;
use opencv::core::{self, Mat, Point2d, Rect, Vector};
use opencv::prelude::*;

use nalgebra::Matrix3;

use super::calibration::{angles, apply, theta1, Calibration, Markers};
use super::detect::{roi_around, Blob, Detector};
use super::jpeg::{JpegDecoder, JpegError};
pub use super::motion::Lookahead;
use super::motion::{moved, predict, State};
use super::pixels::Pixels;
use super::search::{best, search};

/// Why a frame could not be tracked.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    /// OpenCV failed.
    #[error(transparent)]
    OpenCv(#[from] opencv::Error),
    /// The frame's JPEG did not decode.
    #[error(transparent)]
    Jpeg(#[from] JpegError),
}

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

/// The fixed camera's fiducial when last seen: its recorded pixel and the
/// table angle it gave.
#[derive(Debug, Clone, Copy)]
struct Seen {
    at: State,
    psi_rad: f64,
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
    /// A fixed camera's fiducial finder and where it last saw the fiducial.
    fiducial: Option<(Detector, Option<Seen>)>,
    /// Decodes what a JPEG frame's tracking looks at.
    jpeg: JpegDecoder,
    /// Where its states go for the readers ahead ([`Tracker::publish_to`]).
    lookahead: Option<Lookahead>,
    /// The smallest marker seen, and the fiducial's last area [px]: how far
    /// a search for a lost one may shrink the frame ([`search`]).
    marker_area_px: Option<f64>,
    fiducial_area_px: Option<f64>,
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
            jpeg: JpegDecoder::new().map_err(|e| opencv::Error::new(core::StsError, e.to_string()))?,
            lookahead: None,
            marker_area_px: None,
            fiducial_area_px: None,
            roi_half_px: 40,
            gate_px: 25.0,
        })
    }

    /// Publishes the track states to `lookahead` after each frame.
    pub fn publish_to(&mut self, lookahead: Lookahead) {
        self.lookahead = Some(lookahead);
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
    pub fn track(&mut self, bgr: &Mat, t_s: f64, frame: u64) -> Result<FrameTrack, TrackError> {
        self.track_at(bgr, t_s, frame, None)
    }

    /// Tracks one BGR frame; `shaft_rad`, the main shaft's angle at the
    /// frame's time (telemetry), places a fixed camera's table. Without it a
    /// fixed camera's fiducial does; a co-rotating camera needs neither.
    pub fn track_at(
        &mut self,
        bgr: &Mat,
        t_s: f64,
        frame: u64,
        shaft_rad: Option<f64>,
    ) -> Result<FrameTrack, TrackError> {
        let mut px = Pixels::Borrowed(bgr);
        self.track_pixels(&mut px, t_s, frame, shaft_rad)
    }

    /// Tracks one frame as its camera gave it, decoding of a JPEG only what
    /// it looks at: the regions around each marker's (and a fixed camera's
    /// fiducial's) prediction, in one pass, and the whole frame only to
    /// search for one lost. `shaft_rad` as in [`Tracker::track_at`].
    pub fn track_pixels(
        &mut self,
        px: &mut Pixels,
        t_s: f64,
        frame: u64,
        shaft_rad: Option<f64>,
    ) -> Result<FrameTrack, TrackError> {
        let fixed = self.cal.fixed.is_some();
        let want_fiducial = fixed && shaft_rad.is_none() && self.fiducial.is_some();
        let fid_rect = want_fiducial
            .then(|| self.fiducial.as_ref().and_then(|(_, seen)| *seen))
            .flatten()
            .map(|s| {
                let (u, v) = predict(&s.at, t_s);
                roi_around(u, v, self.roi_half_px)
            });
        let marker_rects: Vec<Option<Rect>> = self
            .state
            .iter()
            .map(|s| {
                s.map(|s| {
                    let (u, v) = predict(&s, t_s);
                    roi_around(u, v, self.roi_half_px)
                })
            })
            .collect();
        let rects: Vec<Rect> = fid_rect.iter().chain(marker_rects.iter().flatten()).copied().collect();
        let mut regions = px.regions(&rects, &mut self.jpeg)?.into_iter();
        let fid_region = fid_rect.and_then(|_| regions.next());
        let psi = match (&self.cal.fixed, shaft_rad) {
            (None, _) => None,
            (Some(f), Some(a)) => Some(f.psi_rad(a)),
            (Some(_), None) => self.psi_from_fiducial(px, fid_region, t_s)?,
        };
        if fixed {
            self.map = self.cal.pixel_to_table_map(psi);
        }
        let mut near: [Option<Vec<Blob>>; 2] = [None, None];
        for (slot, r) in near.iter_mut().zip(&marker_rects) {
            if r.is_some() {
                if let Some((rect, img)) = regions.next() {
                    *slot = Some(self.detector.detect_at(&img, rect)?);
                }
            }
        }
        let mut t = self.track_mapped(px, near, t_s, frame)?;
        t.psi_rad = psi;
        if let Some(l) = &self.lookahead {
            let fid = self.fiducial.as_ref().and_then(|(_, seen)| seen.map(|s| s.at));
            l.publish(
                self.state.iter().flatten().copied().chain(fid).collect(),
                self.roi_half_px,
            );
        }
        Ok(t)
    }

    /// The table angle from the fiducial's blob: the largest near where it was
    /// last seen (`region`), else the largest in the whole frame.
    fn psi_from_fiducial(
        &mut self,
        px: &mut Pixels,
        region: Option<(Rect, Mat)>,
        t_s: f64,
    ) -> Result<Option<f64>, TrackError> {
        let (Some(f), Some(k)) = (self.cal.fixed.as_ref(), self.cal.camera_matrix()) else {
            return Ok(None);
        };
        let Some(fid) = &f.fiducial else { return Ok(None) };
        let Some((det, seen)) = &mut self.fiducial else {
            return Ok(None);
        };
        let last = *seen;
        let largest = |blobs: Vec<Blob>| blobs.into_iter().max_by(|a, b| a.area_px.total_cmp(&b.area_px));
        let mut blob = match region {
            Some((rect, img)) => largest(det.detect_at(&img, rect)?),
            None => None,
        };
        if blob.is_none() {
            let area = last.map(|s| s.at.area).or(self.fiducial_area_px);
            blob = largest(search(px, &mut self.jpeg, det, area, self.roi_half_px)?);
        }
        let Some(b) = blob else {
            self.forget_fiducial(t_s);
            return Ok(None);
        };
        let (u, v) = self.undistort(b.u_px, b.v_px)?;
        let (mut psi, mut miss_px) = f.psi_from_point(&k, fid.table_m, u, v, last.map(|s| s.psi_rad));
        if miss_px >= 3.0 && last.is_some() {
            // The table turned further than the search near the last angle
            // covers (frames lost, or a recording played again): all round.
            (psi, miss_px) = f.psi_from_point(&k, fid.table_m, u, v, None);
        }
        // The fiducial sweeps a circle: a blob a few pixels off it is not the fiducial.
        if miss_px >= 3.0 {
            self.forget_fiducial(t_s);
            return Ok(None);
        }
        let at = moved(last.map(|s| s.at), b, t_s);
        self.fiducial_area_px = Some(b.area_px);
        if let Some((_, seen)) = &mut self.fiducial {
            *seen = Some(Seen { at, psi_rad: psi });
        }
        Ok(Some(psi))
    }

    /// The fiducial not seen at `t_s`: its last sighting is kept for half a
    /// second (a prediction to search near), then the search is the whole frame.
    fn forget_fiducial(&mut self, t_s: f64) {
        if let Some((_, seen)) = &mut self.fiducial {
            if seen.is_some_and(|s| t_s - s.at.t_s > 0.5) {
                *seen = None;
            }
        }
    }

    fn track_mapped(
        &mut self,
        px: &mut Pixels,
        near: [Option<Vec<Blob>>; 2],
        t_s: f64,
        frame: u64,
    ) -> Result<FrameTrack, TrackError> {
        let chosen = self.choose(px, near, t_s)?;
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

    /// Each marker's blob: among those `near` its prediction, then in the
    /// whole frame for one lost: within three gates of its prediction (a
    /// marker that left its search window, or reappeared from behind the
    /// other puck), and once its track is forgotten (half a second) wherever
    /// the chain's geometry agrees with the other marker still tracked;
    /// never one blob for both.
    fn choose(
        &mut self,
        px: &mut Pixels,
        near: [Option<Vec<Blob>>; 2],
        t_s: f64,
    ) -> Result<[Option<Blob>; 2], TrackError> {
        let mut chosen: [Option<Blob>; 2] = [None, None];
        for ((slot, state), blobs) in chosen.iter_mut().zip(self.state).zip(&near) {
            if let (Some(s), Some(blobs)) = (state, blobs) {
                let (pu, pv) = predict(&s, t_s);
                *slot = best(blobs, pu, pv, s.area, self.gate_px);
            }
        }
        if chosen.iter().any(Option::is_none) {
            let blobs = search(
                px,
                &mut self.jpeg,
                &mut self.detector,
                self.marker_area_px,
                self.roi_half_px,
            )?;
            let pair = self.acquire(&blobs)?;
            // Near its prediction first (a marker that moved a little more than its window).
            for (slot, state) in chosen.iter_mut().zip(self.state) {
                if let (None, Some(s)) = (*slot, state) {
                    let (pu, pv) = predict(&s, t_s);
                    *slot = best(&blobs, pu, pv, s.area, 3.0 * self.gate_px);
                }
            }
            if chosen.iter().all(Option::is_none) {
                // Both gone from where they were going (the view changed: one
                // puck can hide the other, not both), or nothing tracked yet:
                // the pair the chain's geometry picks.
                chosen = pair;
            } else {
                for i in 0..2 {
                    // Re-acquire a forgotten marker only if the chain agrees
                    // with the one still tracked (a distractor seldom does).
                    if let (None, None, Some(mine), Some(other), Some(tracked)) =
                        (chosen[i], self.state[i], pair[i], pair[1 - i], chosen[1 - i])
                    {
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
        self.state[i] = Some(moved(self.state[i], b, t_s));
        self.marker_area_px = Some(self.marker_area_px.map_or(b.area_px, |a| a.min(b.area_px)));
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
