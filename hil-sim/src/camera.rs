//! The synthetic camera: renders the true marker positions through a
//! calibration (homography, intrinsics, lens distortion) into BGR frames:
//! two red discs on a dark background, blurred, with sensor noise, and
//! optional distractors, occlusions and dropped frames.

use std::path::Path;

use nalgebra::Matrix3;
use opencv::core::{self, Mat, Scalar, Size, CV_8UC3};
use opencv::imgproc;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;
use tetherlab::csv_rows::{
    self,
    run::{FrameTimeRow, TruthRow},
};
use tetherlab::vision::source::FrameTruth;
use tetherlab::vision::Calibration;

/// Rendering options.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraOptions {
    /// Marker disc radius on the table [m].
    pub marker_radius_m: f64,
    /// Gaussian blur sigma [px] (0: none).
    pub blur_px: f64,
    /// Sensor noise standard deviation [grey levels].
    pub noise: f64,
    /// Fixed reddish distractors: table position [m] and radius [m].
    pub distractors: Vec<([f64; 2], f64)>,
    /// Occlusions: `(t_from_s, t_to_s, marker)` with marker 0 = climber, 1 = subsatellite.
    pub occlusions: Vec<(f64, f64, usize)>,
    /// Frame numbers not written (dropped by the camera).
    pub dropped: Vec<u64>,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            marker_radius_m: 0.008,
            blur_px: 1.0,
            noise: 3.0,
            distractors: Vec::new(),
            occlusions: Vec::new(),
            dropped: Vec::new(),
            seed: 1,
        }
    }
}

/// One true state to render: time, the state shown and the two marker
/// table positions [m].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerTruth {
    /// Time [s].
    pub t_s: f64,
    /// L1 [m] (for the truth record; the picture shows the markers).
    pub l1_m: f64,
    /// th1, th2 [rad] (for the truth record).
    pub theta_rad: [f64; 2],
    /// Climber [m].
    pub climber_m: [f64; 2],
    /// Subsatellite [m].
    pub sub_m: [f64; 2],
    /// The main shaft's angle [rad]: where a fixed camera sees the table
    /// (a co-rotating camera ignores it).
    pub shaft_rad: f64,
}

/// Renders calibration-consistent frames.
#[derive(Debug)]
pub struct Camera {
    cal: Calibration,
    opts: CameraOptions,
    /// Sensor noise frames (CV_16SC3), drawn once and cycled: drawing
    /// Gaussian noise for every pixel of every frame dominated the render time.
    noise: Vec<Mat>,
    /// The background as blurred (a constant image blurs to itself), alone
    /// and plus each noise frame: what a frame is away from the markers.
    background: Mat,
    noisy_backgrounds: Vec<Mat>,
}

/// The pixel rectangles to redraw: each splat's bounding box grown by
/// `margin`, clipped to the frame, overlapping ones merged.
fn patches(splats: &[Vec<(i32, i32, f32)>], margin: i32, w: i32, h: i32) -> Vec<core::Rect> {
    let mut rects: Vec<(i32, i32, i32, i32)> = splats
        .iter()
        .filter(|s| !s.is_empty())
        .map(|s| {
            let (x0, x1) = s.iter().fold((i32::MAX, i32::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
            let (y0, y1) = s.iter().fold((i32::MAX, i32::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
            (
                (x0 - margin).max(0),
                (y0 - margin).max(0),
                (x1 + margin + 1).min(w),
                (y1 + margin + 1).min(h),
            )
        })
        .filter(|r| r.0 < r.2 && r.1 < r.3)
        .collect();
    // Merge until no two overlap (a handful of rectangles).
    let mut merged = true;
    while merged {
        merged = false;
        'outer: for i in 0..rects.len() {
            for j in i + 1..rects.len() {
                let (a, b) = (rects[i], rects[j]);
                if a.0 < b.2 && b.0 < a.2 && a.1 < b.3 && b.1 < a.3 {
                    rects[i] = (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3));
                    rects.swap_remove(j);
                    merged = true;
                    break 'outer;
                }
            }
        }
    }
    rects
        .into_iter()
        .map(|r| core::Rect::new(r.0, r.1, r.2 - r.0, r.3 - r.1))
        .collect()
}

/// Noise frames in the bank (prime, so it does not beat with the frame rate).
const NOISE_BANK: u64 = 17;

impl Camera {
    /// A camera for `cal`.
    pub fn new(cal: &Calibration, opts: CameraOptions) -> Self {
        let (w, hgt) = (cal.camera.width_px as i32, cal.camera.height_px as i32);
        let mut noise = Vec::new();
        if opts.noise > 0.0 {
            for k in 0..NOISE_BANK {
                let Ok(mut m) = Mat::new_rows_cols_with_default(hgt, w, core::CV_16SC3, Scalar::all(0.0)) else {
                    break;
                };
                let seed = opts.seed.wrapping_mul(1_000_003).wrapping_add(k) % i32::MAX as u64;
                if core::set_rng_seed(seed as i32).is_err()
                    || core::randn(&mut m, &Scalar::all(0.0), &Scalar::all(opts.noise)).is_err()
                {
                    break;
                }
                noise.push(m);
            }
        }
        let background =
            Mat::new_rows_cols_with_default(hgt, w, CV_8UC3, Scalar::new(18.0, 18.0, 22.0, 0.0)).unwrap_or_default();
        let noisy_backgrounds = noise
            .iter()
            .map_while(|n| {
                let mut sum = Mat::default();
                core::add(&background, n, &mut sum, &core::no_array(), CV_8UC3).ok()?;
                Some(sum)
            })
            .collect();
        Self {
            cal: cal.clone(),
            opts,
            noise,
            background,
            noisy_backgrounds,
        }
    }

    /// The table-to-pixel map (undistorted) with the main shaft at `shaft_rad`.
    fn map(&self, shaft_rad: f64) -> Matrix3<f64> {
        let psi = self.cal.fixed.as_ref().map(|f| f.psi_rad(shaft_rad));
        self.cal.table_to_pixel(psi).unwrap_or_else(Matrix3::identity)
    }

    /// The recorded (distorted) pixel of a table point (a fixed camera: with
    /// the main shaft at 0).
    pub fn project(&self, p: [f64; 2]) -> [f64; 2] {
        self.project_with(&self.map(0.0), p)
    }

    /// The recorded (distorted) pixel of a table point through map `h`.
    pub fn project_with(&self, h: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
        let q = h * nalgebra::Vector3::new(p[0], p[1], 1.0);
        let (u, v) = (q[0] / q[2], q[1] / q[2]);
        let c = &self.cal.camera;
        let (Some(fx), Some(fy), Some(cx), Some(cy)) = (c.fx, c.fy, c.cx, c.cy) else {
            return [u, v];
        };
        let [k1, k2, p1, p2, k3] = c.dist;
        let (x, y) = ((u - cx) / fx, (v - cy) / fy);
        let r2 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        [cx + fx * xd, cy + fy * yd]
    }

    /// The frames' width and height [px] (the calibration's).
    pub fn size_px(&self) -> (i32, i32) {
        (self.cal.camera.width_px as i32, self.cal.camera.height_px as i32)
    }

    /// Renders frame `index` of state `s`. Only the pixels near a marker are
    /// drawn, blurred and noised each frame: the rest of the frame is the
    /// background as blurred and noised once (a constant image blurs to
    /// itself), so the result is the same as blurring and noising the whole
    /// frame, at a fraction of the cost on a large sensor.
    pub fn render(&self, s: &MarkerTruth, index: u64) -> opencv::Result<Mat> {
        let (w, h) = (self.cal.camera.width_px as i32, self.cal.camera.height_px as i32);
        let map = self.map(s.shaft_rad);
        let mut discs: Vec<([f64; 2], f64)> = Vec::new();
        let visible = self.visible(s.t_s);
        for (m, shown) in [s.climber_m, s.sub_m].into_iter().zip(visible) {
            if shown {
                discs.push((m, self.opts.marker_radius_m));
            }
        }
        discs.extend(self.opts.distractors.iter().copied());
        let mut splats: Vec<Vec<(i32, i32, f32)>> = discs.iter().map(|&(c, r)| self.splat(&map, c, r)).collect();
        // A fixed camera's fiducial, in its own colour: the last splat.
        let fiducial = self.cal.fixed.as_ref().and_then(|f| f.fiducial.as_ref());
        if let Some(f) = fiducial {
            splats.push(self.splat(&map, f.table_m, f.radius_m));
        }
        let red_splats = splats.len() - usize::from(fiducial.is_some());
        let k = (index % NOISE_BANK) as usize;
        let (noise, mut out) = match (self.noise.get(k), self.noisy_backgrounds.get(k)) {
            (Some(n), Some(bg)) => (Some(n), bg.try_clone()?),
            _ => (None, self.background.try_clone()?),
        };
        // The blur reaches 3 sigma (OpenCV's kernel); twice that keeps patch edges at the background.
        let margin = 2 * (3.0 * self.opts.blur_px).ceil() as i32 + 2;
        for roi in patches(&splats, margin, w, h) {
            let (rw, rh) = (roi.width, roi.height);
            let mut coverage = vec![0.0f32; (rw * rh) as usize];
            let mut green = vec![0.0f32; (rw * rh) as usize];
            for (n, splat) in splats.iter().enumerate() {
                let cov = if n < red_splats { &mut coverage } else { &mut green };
                for &(x, y, c) in splat {
                    let (lx, ly) = (x - roi.x, y - roi.y);
                    if lx >= 0 && ly >= 0 && lx < rw && ly < rh {
                        cov[(ly * rw + lx) as usize] += c;
                    }
                }
            }
            let mut patch = Mat::new_rows_cols_with_default(rh, rw, CV_8UC3, Scalar::new(18.0, 18.0, 22.0, 0.0))?;
            let data = patch.data_bytes_mut()?;
            for (k, (cov, g)) in coverage.iter().zip(&green).enumerate() {
                let (a, b) = (f64::from(cov.min(1.0)), f64::from(g.min(1.0 - cov.min(1.0))));
                let px = &mut data[3 * k..3 * k + 3];
                px[0] = (18.0 * (1.0 - a - b) + 35.0 * a + 40.0 * b) as u8;
                px[1] = (18.0 * (1.0 - a - b) + 30.0 * a + 200.0 * b) as u8;
                px[2] = (22.0 * (1.0 - a - b) + 225.0 * a + 40.0 * b) as u8;
            }
            let mut blurred = Mat::default();
            if self.opts.blur_px > 0.0 {
                imgproc::gaussian_blur_def(&patch, &mut blurred, Size::new(0, 0), self.opts.blur_px)?;
            } else {
                blurred = patch;
            }
            let mut noised = Mat::default();
            match noise {
                Some(n) => core::add(&blurred, &Mat::roi(n, roi)?, &mut noised, &core::no_array(), CV_8UC3)?,
                None => noised = blurred,
            }
            let mut dst = Mat::roi_mut(&mut out, roi)?;
            noised.copy_to(&mut dst)?;
        }
        Ok(out)
    }

    /// A disc's image as bilinear splats `(x, y, coverage)`: a fine grid of
    /// table points (a quarter pixel apart) projected through the lens, edges included.
    fn splat(&self, map: &Matrix3<f64>, c: [f64; 2], r: f64) -> Vec<(i32, i32, f32)> {
        let area_px = self.image_area(map, c, r);
        let r_px = (area_px / std::f64::consts::PI).sqrt();
        let n = ((4.0 * r_px).ceil() as usize).clamp(8, 120);
        let mut samples = 0usize;
        let mut acc: Vec<(i32, i32, f32)> = Vec::new();
        for a in 0..2 * n {
            for b in 0..2 * n {
                let (dx, dy) = ((a as f64 + 0.5) / n as f64 - 1.0, (b as f64 + 0.5) / n as f64 - 1.0);
                if dx * dx + dy * dy > 1.0 {
                    continue;
                }
                samples += 1;
                let [u, v] = self.project_with(map, [c[0] + r * dx, c[1] + r * dy]);
                let (u0, v0) = (u.floor(), v.floor());
                let (fu, fv) = ((u - u0) as f32, (v - v0) as f32);
                for (du, dv, wgt) in [
                    (0, 0, (1.0 - fu) * (1.0 - fv)),
                    (1, 0, fu * (1.0 - fv)),
                    (0, 1, (1.0 - fu) * fv),
                    (1, 1, fu * fv),
                ] {
                    acc.push((u0 as i32 + du, v0 as i32 + dv, wgt));
                }
            }
        }
        // Normalise: the disc's image area in pixels spread over its samples.
        let per_sample = (area_px / samples.max(1) as f64) as f32;
        for p in &mut acc {
            p.2 *= per_sample;
        }
        acc
    }

    /// Area of a disc's image [px^2] (its boundary polygon, projected).
    fn image_area(&self, map: &Matrix3<f64>, c: [f64; 2], r: f64) -> f64 {
        let pts: Vec<[f64; 2]> = (0..256)
            .map(|k| {
                let a = std::f64::consts::TAU * f64::from(k) / 256.0;
                self.project_with(map, [c[0] + r * a.cos(), c[1] + r * a.sin()])
            })
            .collect();
        let mut area = 0.0;
        for i in 0..pts.len() {
            let (p, q) = (pts[i], pts[(i + 1) % pts.len()]);
            area += p[0] * q[1] - q[0] * p[1];
        }
        0.5 * area.abs()
    }

    /// Whether the climber, the subsatellite is in view at `t_s` (not occluded).
    pub fn visible(&self, t_s: f64) -> [bool; 2] {
        std::array::from_fn(|i| {
            !self
                .opts
                .occlusions
                .iter()
                .any(|&(a, b, k)| k == i && t_s >= a && t_s <= b)
        })
    }

    /// What a frame of `s` shows, in truth.
    pub fn truth(&self, s: &MarkerTruth) -> FrameTruth {
        FrameTruth {
            l1_m: s.l1_m,
            theta_rad: s.theta_rad,
            climber_m: s.climber_m,
            sub_m: s.sub_m,
            visible: self.visible(s.t_s),
        }
    }

    /// Writes `video.avi` (MJPG), `frame_times.csv` and `truth.csv` into `dir`.
    pub fn write_recording(&self, dir: &Path, states: &[MarkerTruth], fps: f64) -> anyhow::Result<()> {
        std::fs::create_dir_all(dir)?;
        let (w, h) = (self.cal.camera.width_px as i32, self.cal.camera.height_px as i32);
        let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G')?;
        let mut writer = VideoWriter::new(
            dir.join("video.avi").display().to_string(),
            fourcc,
            fps,
            Size::new(w, h),
            true,
        )?;
        anyhow::ensure!(writer.is_opened()?, "OpenCV cannot write MJPG AVI here");
        let mut times = csv_rows::create::<FrameTimeRow>(&dir.join("frame_times.csv"))?;
        let mut truth = csv_rows::create::<TruthRow>(&dir.join("truth.csv"))?;
        for (k, s) in states.iter().enumerate() {
            let k = k as u64;
            let recorded = !self.opts.dropped.contains(&k);
            truth.serialize(TruthRow::of(k, s.t_s, &self.truth(s), recorded))?;
            if recorded {
                writer.write(&self.render(s, k)?)?;
                times.serialize(FrameTimeRow { frame: k, t_s: s.t_s })?;
            }
        }
        writer.release()?;
        times.flush()?;
        truth.flush()?;
        Ok(())
    }
}
