//! Finding markers without a prediction: the coarse search of a whole
//! frame, and the choice of a blob near a prediction.

use opencv::core::Rect;

use super::detect::{roi_around, Blob, Detector};
use super::jpeg::JpegDecoder;
use super::pixels::Pixels;
use super::track::TrackError;

/// The least area a marker keeps on the shrunk frame of a search [px]
/// (a disc of 2 px radius: the detector's 3x3 opening keeps it).
const COARSE_MIN_AREA_PX: f64 = 12.0;

/// Blobs of `det` anywhere in the frame. The frame is searched shrunk (in
/// the DCT domain for a JPEG) by the largest of 8, 4, 2 that keeps a blob of
/// `area_px` at [`COARSE_MIN_AREA_PX`] or more, and each blob found there is
/// measured at full resolution in the region around it (as tracking
/// measures), so a search costs a small fraction of a whole decode and
/// detection. Without an area seen yet, a frame of 2000 px or more across
/// is searched at half size, a smaller one whole.
pub(super) fn search(
    px: &mut Pixels,
    dec: &mut JpegDecoder,
    det: &mut Detector,
    area_px: Option<f64>,
    half_px: i32,
) -> Result<Vec<Blob>, TrackError> {
    let denom = match area_px {
        Some(a) => [8, 4, 2]
            .into_iter()
            .find(|&d| a / f64::from(d * d) >= COARSE_MIN_AREA_PX)
            .unwrap_or(1),
        None if px.size().0 >= 2000 => 2,
        None => 1,
    };
    if denom == 1 {
        return Ok(det.detect(px.whole(dec)?, None)?);
    }
    let small = px.coarse(denom, dec)?;
    let coarse = det.shrunk(denom)?.detect(&small, None)?;
    let full = |x: f64| (x + 0.5) * f64::from(denom) - 0.5;
    let rects: Vec<Rect> = coarse
        .iter()
        .map(|b| roi_around(full(b.u_px), full(b.v_px), half_px))
        .collect();
    let mut out: Vec<Blob> = Vec::new();
    for (rect, img) in px.regions(&rects, dec)? {
        for b in det.detect_at(&img, rect)? {
            if !out.iter().any(|o| (o.u_px - b.u_px).hypot(o.v_px - b.v_px) < 2.0) {
                out.push(b);
            }
        }
    }
    Ok(out)
}

/// The blob nearest the prediction within the gate and of a similar size.
pub(super) fn best(blobs: &[Blob], pu: f64, pv: f64, area: f64, gate: f64) -> Option<Blob> {
    blobs
        .iter()
        .filter(|b| b.area_px > 0.4 * area && b.area_px < 2.5 * area)
        .map(|b| ((b.u_px - pu).hypot(b.v_px - pv), *b))
        .filter(|(d, _)| *d <= gate)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, b)| b)
}
