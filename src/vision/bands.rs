//! Decoding only part of a JPEG: the full-resolution regions around the
//! markers ([`decode_regions`]). The tracker asks for these instead of a
//! whole frame: the markers cover well under 1 % of the image.
//!
//! Why not a DCT-scaled coarse pass (libjpeg-turbo's 1/2 to 1/8 scaling) to
//! find them: on the simulated camera's noisy 1280x1024 frames a whole decode
//! takes 5.2 ms, a 1/8 decode 2.5 ms (the entropy decoding of every block is
//! most of the work either way), and the regions of two predicted markers
//! 1.0 to 2.3 ms (depending on how low they lie). A marker of 5 px radius is
//! under a pixel at 1/8. So markers are found where they are predicted, and a
//! lost one is searched for in a whole decode ([`super::pixels::Pixels::whole`]).
//!
//! Regions go through libjpeg-turbo's libjpeg API (the `jpeg-bands` crate, built
//! against the system's library): the rows above a region are
//! entropy-decoded only, the rows below the last region are not read, and
//! columns outside the regions' span are neither transformed nor
//! colour-converted. A JPEG with restart markers at every MCU row is cut
//! into the strips that hold each band first ([`super::restart`]): then the
//! rows above a band are not even entropy-decoded. With restart intervals
//! shorter than a row, each region is decoded from the intervals that hold
//! it, columns included ([`super::restart::slice_rect`]). Inside a region the pixels
//! are libjpeg's (the accurate integer IDCT and smooth chroma upsampling, as
//! [`super::jpeg`] decodes), either way.

use jpeg_bands::{decode_bands, Band};
use opencv::core::{Mat, Rect, Scalar, CV_8UC3};
use opencv::prelude::*;

use super::jpeg::JpegError;
use super::restart::{intervals_per_row, slice_rect, slice_rows, Slice};

/// Columns decoded beyond the regions on each side [px] (an iMCU).
const CROP_MARGIN_PX: i32 = 16;

/// Rows closer than this are decoded through rather than skipped: skipping
/// restarts libjpeg's row machinery, not worth it for a few rows [px].
const MERGE_GAP_PX: i32 = 16;

/// Decodes the full-resolution pixels of `rects` (each clipped to the
/// `width` × `height` image; an empty one gives an empty image) of `jpeg`,
/// in one pass, as BGR images in the order asked. Also returns libjpeg's
/// warning count (corrupt data it decoded anyway).
pub fn decode_regions(jpeg: &[u8], width: i32, height: i32, rects: &[Rect]) -> Result<(Vec<Mat>, u32), JpegError> {
    let full = Rect::new(0, 0, width, height);
    let clipped: Vec<Rect> = rects.iter().map(|&r| r & full).collect();
    let live: Vec<Rect> = clipped
        .iter()
        .copied()
        .filter(|r| r.width > 0 && r.height > 0)
        .collect();
    if live.is_empty() {
        return Ok((clipped.iter().map(|_| Mat::default()).collect(), 0));
    }
    if intervals_per_row(jpeg).is_some_and(|n| n > 1) {
        // Restart intervals shorter than a row: each region from its own intervals.
        if let Some(decoded) = clipped
            .iter()
            .map(|&r| decode_sliced(jpeg, r))
            .collect::<Option<Vec<_>>>()
        {
            let mut warnings = 0;
            let images = decoded
                .into_iter()
                .map(|d| {
                    d.map(|(m, w)| {
                        warnings += w;
                        m
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
            return Ok((images, warnings));
        }
    }
    // One iMCU (16 px) wider each side than asked: libjpeg's smooth chroma
    // upsampling repeats the edge samples at a crop's borders, so the
    // columns asked for keep the whole frame's pixels only inside a margin.
    let x0 = (live.iter().map(|r| r.x).min().unwrap_or(0) - CROP_MARGIN_PX).max(0);
    let x1 = (live.iter().map(|r| r.x + r.width).max().unwrap_or(0) + CROP_MARGIN_PX).min(width);
    let bands = bands_of(&live);
    let rows: i32 = bands.iter().map(|b| b.y1 - b.y0).sum();
    let stride = 3 * width as usize;
    let mut buf = vec![0u8; stride * rows as usize];
    let refused = |e: jpeg_bands::JpegRefused| JpegError::Partial(e.0);
    let slices: Option<Vec<Slice>> = bands.iter().map(|b| slice_rows(jpeg, b.y0, b.y1)).collect();
    let got = match slices {
        // Restart markers: each band from the strips that hold it alone.
        Some(slices) => {
            let (mut got, mut at) = (None, 0usize);
            for (b, s) in bands.iter().zip(&slices) {
                let n = (b.y1 - b.y0) as usize;
                let band = [Band {
                    y0: b.y0 - s.y0,
                    y1: b.y1 - s.y0,
                }];
                let out = &mut buf[at * stride..(at + n) * stride];
                let d = decode_bands(&s.jpeg, x0, x1 - x0, &band, out, stride).map_err(refused)?;
                got = Some(got.map_or(d, |g: jpeg_bands::Decoded| jpeg_bands::Decoded {
                    warnings: g.warnings + d.warnings,
                    ..g
                }));
                at += n;
            }
            got.ok_or(JpegError::NoImage)?
        }
        None => decode_bands(jpeg, x0, x1 - x0, &bands, &mut buf, stride).map_err(refused)?,
    };
    let x = got.x;
    let images = clipped
        .iter()
        .map(|&r| cut(&buf, stride, &bands, x, r))
        .collect::<opencv::Result<Vec<_>>>()?;
    Ok((images, got.warnings))
}

/// Rect `r` (inside the frame) from the restart intervals that hold it
/// ([`slice_rect`]); `None` if the JPEG cannot be sliced there.
fn decode_sliced(jpeg: &[u8], r: Rect) -> Option<Result<(Mat, u32), JpegError>> {
    if r.width <= 0 || r.height <= 0 {
        return Some(Ok((Mat::default(), 0)));
    }
    let s = slice_rect(jpeg, r.y, r.y + r.height, r.x, r.x + r.width)?;
    let band = [Band {
        y0: r.y - s.y0,
        y1: r.y + r.height - s.y0,
    }];
    // The slice is a few intervals wide: decoded across (no crop edge near
    // the region), the region's rows only.
    let stride = 3 * s.width as usize;
    let mut buf = vec![0u8; stride * r.height as usize];
    let (x, w) = (r.x - s.x0, r.width);
    let decoded = decode_bands(&s.jpeg, 0, s.width, &band, &mut buf, stride)
        .map_err(|e| JpegError::Partial(e.0))
        .and_then(|d| {
            let inner = Rect::new(x, band[0].y0, w, r.height);
            let m = cut(&buf, stride, &band, d.x, inner)?;
            Ok((m, d.warnings))
        });
    Some(decoded)
}

/// The row bands covering `rects`: sorted, merged when they overlap or lie
/// within [`MERGE_GAP_PX`] of each other.
fn bands_of(rects: &[Rect]) -> Vec<Band> {
    let mut spans: Vec<(i32, i32)> = rects.iter().map(|r| (r.y, r.y + r.height)).collect();
    spans.sort_unstable();
    let mut out: Vec<Band> = Vec::new();
    for (y0, y1) in spans {
        match out.last_mut() {
            Some(b) if y0 <= b.y1 + MERGE_GAP_PX => b.y1 = b.y1.max(y1),
            _ => out.push(Band { y0, y1 }),
        }
    }
    out
}

/// Rect `r` out of the stacked band rows (columns from `x`).
fn cut(buf: &[u8], stride: usize, bands: &[Band], x: i32, r: Rect) -> opencv::Result<Mat> {
    if r.width <= 0 || r.height <= 0 {
        return Ok(Mat::default());
    }
    let mut m = Mat::new_rows_cols_with_default(r.height, r.width, CV_8UC3, Scalar::all(0.0))?;
    let row_bytes = 3 * r.width as usize;
    let dst = m.data_bytes_mut()?;
    for dy in 0..r.height {
        let y = r.y + dy;
        let mut stacked = 0;
        for b in bands {
            if (b.y0..b.y1).contains(&y) {
                let from = (stacked + y - b.y0) as usize * stride + 3 * (r.x - x) as usize;
                dst[dy as usize * row_bytes..][..row_bytes].copy_from_slice(&buf[from..from + row_bytes]);
                break;
            }
            stacked += b.y1 - b.y0;
        }
    }
    Ok(m)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::vision::jpeg::JpegDecoder;
    use opencv::core::{Point, Vector};
    use opencv::{imgcodecs, imgproc};

    /// A noisy 4:2:0 scene (as a camera's): where a partial decode would go wrong.
    fn jpeg(w: i32, h: i32) -> Vec<u8> {
        jpeg_rst(w, h, 0)
    }

    /// The same with restart markers every `rst` MCUs (0: none).
    pub(crate) fn jpeg_rst(w: i32, h: i32, rst: i32) -> Vec<u8> {
        let mut img = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0)).expect("mat");
        let mut noise = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(0.0)).expect("mat");
        opencv::core::randn(&mut noise, &Scalar::all(0.0), &Scalar::all(6.0)).expect("noise");
        let mut noisy = Mat::default();
        opencv::core::add(&img, &noise, &mut noisy, &opencv::core::no_array(), -1).expect("add");
        img = noisy;
        for (k, c) in [(0, Point::new(w / 3, h / 4)), (1, Point::new(2 * w / 3, 3 * h / 4))] {
            let colour = Scalar::new(40.0, 35.0 + 20.0 * f64::from(k), 220.0, 0.0);
            imgproc::circle(&mut img, c, 9, colour, -1, imgproc::LINE_AA, 0).expect("circle");
        }
        let mut buf = Vector::<u8>::new();
        let params = Vector::from_slice(&[
            imgcodecs::IMWRITE_JPEG_QUALITY,
            90,
            imgcodecs::IMWRITE_JPEG_RST_INTERVAL,
            rst,
        ]);
        imgcodecs::imencode(".jpg", &img, &mut buf, &params).expect("encode");
        buf.to_vec()
    }

    fn max_diff(a: &Mat, b: &Mat) -> f64 {
        let mut d = Mat::default();
        opencv::core::absdiff(a, b, &mut d).expect("diff");
        let mut max = 0.0;
        opencv::core::min_max_loc(
            &d.reshape(1, 0).expect("one channel"),
            None,
            Some(&mut max),
            None,
            None,
            &opencv::core::no_array(),
        )
        .expect("max");
        max
    }

    #[test]
    fn regions_hold_the_full_decode_s_pixels() {
        let (w, h) = (640, 480);
        // Without restart markers, with one every MCU row (cut into strips),
        // and every 4 MCUs (each region from its own intervals).
        for j in [jpeg(w, h), jpeg_rst(w, h, w / 16), jpeg_rst(w, h, 4)] {
            regions_match(&j, w, h);
        }
    }

    fn regions_match(j: &[u8], w: i32, h: i32) {
        // Unaligned to the 16 px MCUs, one band skipped to, two on the same rows, one at the edge.
        let rects = [
            Rect::new(203, 101, 41, 37),
            Rect::new(421, 355, 41, 41),
            Rect::new(37, 349, 30, 40),
            Rect::new(600, 440, 40, 40),
        ];
        check_regions(j, w, h, &rects);
        // A crop starting on an iMCU boundary and ending on an even column inside the frame
        // (where a crop's own chroma edge would differ), alone.
        check_regions(j, w, h, &[Rect::new(160, 200, 82, 40)]);
        check_regions(j, w, h, &[Rect::new(0, 0, 81, 81)]);
    }

    fn check_regions(j: &[u8], w: i32, h: i32, rects: &[Rect]) {
        let full = JpegDecoder::new().expect("decoder").decode(j).expect("decodes");
        let (regions, warnings) = decode_regions(j, w, h, rects).expect("decodes");
        assert_eq!(warnings, 0);
        for (r, m) in rects.iter().zip(&regions) {
            assert_eq!((m.cols(), m.rows()), (r.width, r.height));
            let want = Mat::roi(&full, *r).expect("roi").try_clone().expect("copy");
            assert_eq!(
                max_diff(m, &want),
                0.0,
                "region {r:?}: the same library, the same pixels"
            );
        }
    }

    #[test]
    fn regions_are_clipped_to_the_frame_and_one_outside_is_empty() {
        let (w, h) = (320, 240);
        let j = jpeg(w, h);
        let rects = [
            Rect::new(-10, -10, 30, 30),
            Rect::new(400, 10, 20, 20),
            Rect::new(300, 220, 40, 40),
        ];
        let (regions, _) = decode_regions(&j, w, h, &rects).expect("decodes");
        assert_eq!((regions[0].cols(), regions[0].rows()), (20, 20));
        assert!(regions[1].empty());
        assert_eq!((regions[2].cols(), regions[2].rows()), (20, 20));
        assert!(decode_regions(&j, w, h, &[]).expect("nothing asked").0.is_empty());
    }

    #[test]
    fn a_broken_jpeg_is_an_error_and_a_cut_one_decodes_with_a_warning() {
        let (w, h) = (320, 240);
        let j = jpeg(w, h);
        let r = [Rect::new(10, 10, 20, 20)];
        assert!(matches!(
            decode_regions(b"not a jpeg", w, h, &r),
            Err(JpegError::Partial(_))
        ));
        assert!(decode_regions(&j[..40], w, h, &r).is_err());
        // Cut in its data: libjpeg decodes what is there and warns.
        let (_, warnings) = decode_regions(&j[..j.len() / 2], w, h, &[Rect::new(10, 200, 20, 20)]).expect("decodes");
        assert!(warnings > 0);
    }
}
