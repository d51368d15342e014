//! Marker detection with OpenCV: BGR to HSV, the hue bands (both red ones
//! for the red markers), morphological opening, connected components, then
//! a sub-pixel centroid of each blob weighted by how much its colour's
//! channel exceeds the other two (zero on the grey background).

use opencv::core::{self, Mat, Point, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

use super::calibration::Markers;

/// One blob that passed the colour and area tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid column [px] in the full (distorted) image.
    pub u_px: f64,
    /// Centroid row [px].
    pub v_px: f64,
    /// Area [px].
    pub area_px: f64,
}

/// Reusable buffers of the detector.
#[derive(Debug)]
pub struct Detector {
    markers: Markers,
    hsv: Mat,
    mask: Mat,
    band: Mat,
    clean: Mat,
    labels: Mat,
    stats: Mat,
    centroids: Mat,
    kernel: Mat,
    /// The BGR channel of the markers' colour (2: red).
    channel: usize,
}

impl Detector {
    /// A detector for the calibration's marker settings (red markers).
    pub fn new(markers: &Markers) -> opencv::Result<Self> {
        Self::with_channel(markers, 2)
    }

    /// A detector for markers of the colour of their hue bands (red, green
    /// or blue: the BGR channel whose excess weights the centroid).
    pub fn for_hue(markers: &Markers) -> opencv::Result<Self> {
        let hue = markers
            .hsv_ranges
            .first()
            .map_or(0.0, |r| (f64::from(r[0][0]) + f64::from(r[1][0])) / 2.0);
        let channel = match hue {
            h if (30.0..90.0).contains(&h) => 1,
            h if (90.0..150.0).contains(&h) => 0,
            _ => 2,
        };
        Self::with_channel(markers, channel)
    }

    fn with_channel(markers: &Markers, channel: usize) -> opencv::Result<Self> {
        Ok(Self {
            channel,
            markers: markers.clone(),
            hsv: Mat::default(),
            mask: Mat::default(),
            band: Mat::default(),
            clean: Mat::default(),
            labels: Mat::default(),
            stats: Mat::default(),
            centroids: Mat::default(),
            kernel: imgproc::get_structuring_element_def(imgproc::MORPH_ELLIPSE, Size::new(3, 3))?,
        })
    }

    /// The same detector for an image shrunk `denom` times: its area bounds
    /// divided by `denom²` (at least 1 px).
    pub fn shrunk(&self, denom: i32) -> opencv::Result<Self> {
        let k = f64::from(denom * denom);
        let markers = Markers {
            hsv_ranges: self.markers.hsv_ranges.clone(),
            area_px: [
                (self.markers.area_px[0] / k).max(1.0),
                (self.markers.area_px[1] / k).max(1.0),
            ],
        };
        Self::with_channel(&markers, self.channel)
    }

    /// Blobs in `region`, the pixels of the frame's rectangle `at` (from
    /// [`super::pixels::Pixels::regions`]), in frame coordinates: the same
    /// numbers, to the last bit, as [`Detector::detect`] gives for a blob
    /// inside `at` of the whole frame.
    pub fn detect_at(&mut self, region: &Mat, at: Rect) -> opencv::Result<Vec<Blob>> {
        if region.empty() {
            return Ok(Vec::new());
        }
        self.detect_in(region, at.x, at.y)
    }

    /// Blobs inside `roi` of a BGR frame (the whole frame if `roi` is `None`).
    pub fn detect(&mut self, bgr: &Mat, roi: Option<Rect>) -> opencv::Result<Vec<Blob>> {
        let full = Rect::new(0, 0, bgr.cols(), bgr.rows());
        let r = roi.map_or(full, |r| r & full);
        if r.width <= 0 || r.height <= 0 {
            return Ok(Vec::new());
        }
        let view = Mat::roi(bgr, r)?;
        self.detect_in(&view, r.x, r.y)
    }

    /// Blobs in `view`, whose pixel (0, 0) is the frame's `(x0, y0)`; the
    /// centroids' moments are summed in frame coordinates, so that a blob
    /// measures the same in any view that holds it.
    fn detect_in(
        &mut self,
        view: &(impl MatTraitConst + opencv::core::ToInputArray),
        x0: i32,
        y0: i32,
    ) -> opencv::Result<Vec<Blob>> {
        let r = Rect::new(x0, y0, view.cols(), view.rows());
        self.threshold(view)?;
        let n = imgproc::connected_components_with_stats_def(
            &self.clean,
            &mut self.labels,
            &mut self.stats,
            &mut self.centroids,
        )?;
        let [min_area, max_area] = self.markers.area_px;
        let mut out = Vec::new();
        for label in 1..n {
            let stat = |what| self.stats.at_2d::<i32>(label, what).copied();
            let area = f64::from(stat(imgproc::CC_STAT_AREA)?);
            if area < min_area || area > max_area {
                continue;
            }
            let bbox = Rect::new(
                stat(imgproc::CC_STAT_LEFT)?,
                stat(imgproc::CC_STAT_TOP)?,
                stat(imgproc::CC_STAT_WIDTH)?,
                stat(imgproc::CC_STAT_HEIGHT)?,
            );
            let (m0, mu, mv) = self.moments(view, label, bbox, r)?;
            if m0 <= 0.0 {
                continue;
            }
            out.push(Blob {
                u_px: mu / m0,
                v_px: mv / m0,
                area_px: area,
            });
        }
        Ok(out)
    }
}

impl Detector {
    /// `clean`: the pixels of `view` in any of the hue bands, opened.
    fn threshold(&mut self, view: &(impl MatTraitConst + opencv::core::ToInputArray)) -> opencv::Result<()> {
        imgproc::cvt_color_def(view, &mut self.hsv, imgproc::COLOR_BGR2HSV)?;
        for (i, range) in self.markers.hsv_ranges.iter().enumerate() {
            let bound = |k: usize| {
                Scalar::new(
                    f64::from(range[k][0]),
                    f64::from(range[k][1]),
                    f64::from(range[k][2]),
                    0.0,
                )
            };
            if i == 0 {
                core::in_range(&self.hsv, &bound(0), &bound(1), &mut self.mask)?;
            } else {
                core::in_range(&self.hsv, &bound(0), &bound(1), &mut self.band)?;
                // `clean` as scratch: it is written again below.
                core::bitwise_or_def(&self.mask, &self.band, &mut self.clean)?;
                std::mem::swap(&mut self.mask, &mut self.clean);
            }
        }
        imgproc::morphology_ex_def(&self.mask, &mut self.clean, imgproc::MORPH_OPEN, &self.kernel)
    }

    /// Intensity-weighted moments `(m0, Σ w·u, Σ w·v)` [frame px] of blob
    /// `label`, over its bounding box `bbox` (view px) grown by one pixel:
    /// the soft edge the threshold cut off still counts. The weight is the
    /// colour's excess (red: R - max(G, B)), zero on the dark, grey background.
    fn moments(&self, view: &impl MatTraitConst, label: i32, bbox: Rect, r: Rect) -> opencv::Result<(f64, f64, f64)> {
        let labels = self.labels.data_typed::<i32>()?;
        let cols = r.width as usize;
        let (c, o1, o2) = (self.channel, (self.channel + 1) % 3, (self.channel + 2) % 3);
        let (mut m0, mut mu, mut mv) = (0.0, 0.0, 0.0);
        for y in (bbox.y - 1).max(0)..(bbox.y + bbox.height + 1).min(r.height) {
            let row = view.at_row::<core::Vec3b>(y)?;
            for x in (bbox.x - 1).max(0)..(bbox.x + bbox.width + 1).min(r.width) {
                if !near_label(labels, cols, r.height, y, x, label) {
                    continue;
                }
                let px = row[x as usize];
                let red = f64::from(px[c]) - f64::from(px[o1].max(px[o2]));
                if red <= 0.0 {
                    continue;
                }
                m0 += red;
                mu += red * f64::from(r.x + x);
                mv += red * f64::from(r.y + y);
            }
        }
        Ok((m0, mu, mv))
    }
}

/// Whether pixel `(y, x)` or one of its 8 neighbours is labelled `label`, in
/// a `rows` × `cols` label image stored row by row.
fn near_label(labels: &[i32], cols: usize, rows: i32, y: i32, x: i32, label: i32) -> bool {
    ((y - 1).max(0)..=(y + 1).min(rows - 1)).any(|yy| {
        let row = &labels[yy as usize * cols..(yy as usize + 1) * cols];
        ((x - 1).max(0)..=(x + 1).min(cols as i32 - 1)).any(|xx| row[xx as usize] == label)
    })
}

/// A square region of half-size `half_px` around a point, clipped later to the frame.
pub fn roi_around(u_px: f64, v_px: f64, half_px: i32) -> Rect {
    Rect::new(
        u_px.round() as i32 - half_px,
        v_px.round() as i32 - half_px,
        2 * half_px + 1,
        2 * half_px + 1,
    )
}

/// The blob's centre rounded to a pixel, for overlays.
pub fn centre(b: &Blob) -> Point {
    Point::new(b.u_px.round() as i32, b.v_px.round() as i32)
}
