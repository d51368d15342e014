//! Random access into a JPEG by its restart markers. A baseline JPEG whose
//! restart interval starts every MCU row anew (DRI; many MJPEG cameras
//! write one, and the simulated camera does) is a sequence of independently
//! decodable row strips: the entropy coding restarts, and the DC predictors
//! with it, at each marker. [`slice_rows`] cuts the strips that cover some
//! rows into a JPEG of their own, so that decoding a marker's region costs
//! those rows only, where without restart markers every row above it must be
//! entropy-decoded (most of the cost of a frame).
//!
//! A camera whose restart interval is shorter than a row (a few MCUs, as
//! hardware encoders that work on several stripes at once write) allows the
//! same in columns: [`slice_rect`] takes, of each MCU row, only the
//! intervals that hold a marker's region, so a region costs its own pixels.
//!
//! A slice keeps one MCU of context on each side of what was asked for
//! (where the image has it), so that libjpeg's smooth chroma upsampling
//! gives the pixels asked for exactly the whole frame's decode.

/// A slice of a JPEG: its bytes, and the frame row its first row is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Slice {
    /// A complete JPEG of the strips.
    pub jpeg: Vec<u8>,
    /// The frame row of the slice's row 0 [px].
    pub y0: i32,
    /// The frame column of the slice's column 0 [px].
    pub x0: i32,
    /// The slice's width [px].
    pub width: i32,
}

/// What the headers say, for slicing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Layout {
    /// Offset of SOF's height field (the width follows it).
    height_at: usize,
    height: u32,
    width: u32,
    /// MCU size [px] and MCUs per row.
    mcu_w: u32,
    mcu_h: u32,
    mcus_per_row: u32,
    /// The restart interval [MCUs].
    interval: u32,
    /// Where the entropy-coded data starts (after SOS).
    data_at: usize,
}

/// The JPEG of the strips of `jpeg` covering frame rows `[y0, y1)`, or
/// `None` where it cannot be sliced (no restart interval, one that does not
/// start each MCU row, progressive or unusual files): decode it whole then.
pub fn slice_rows(jpeg: &[u8], y0: i32, y1: i32) -> Option<Slice> {
    slice_rect(jpeg, y0, y1, 0, i32::MAX)
}

/// Restart intervals per MCU row, if `jpeg` can be sliced: above 1, a
/// region's slice ([`slice_rect`]) is narrower than the frame.
pub fn intervals_per_row(jpeg: &[u8]) -> Option<u32> {
    layout(jpeg).map(|l| l.mcus_per_row / l.interval)
}

/// The JPEG of the restart intervals of `jpeg` covering frame rows
/// `[y0, y1)` and columns `[x0, x1)`, or `None` as for [`slice_rows`].
pub fn slice_rect(jpeg: &[u8], y0: i32, y1: i32, x0: i32, x1: i32) -> Option<Slice> {
    let l = layout(jpeg)?;
    let rows = l.height.div_ceil(l.mcu_h);
    let first = (y0.max(0) as u32 / l.mcu_h).saturating_sub(1);
    let last = ((y1.max(0) as u32).div_ceil(l.mcu_h) + 1).min(rows);
    // Intervals per MCU row (the interval divides the row), and the ones
    // holding columns [x0, x1) with an MCU of context each side.
    let per_row = l.mcus_per_row / l.interval;
    let col0 = (x0.max(0) as u32 / l.mcu_w).saturating_sub(1) / l.interval;
    let col1 = ((x1.max(0) as u32).div_ceil(l.mcu_w) + 1)
        .min(l.mcus_per_row)
        .div_ceil(l.interval);
    if first >= last || col0 >= col1 {
        return None;
    }
    let starts = interval_starts(jpeg, l.data_at, (last * per_row) as usize)?;
    let picked = (first..last).flat_map(|r| (col0..col1).map(move |c| (r * per_row + c) as usize));
    let mut out = Vec::with_capacity(jpeg.len() / 4);
    out.extend_from_slice(&jpeg[..l.data_at]);
    let height = ((last - first) * l.mcu_h).min(l.height - first * l.mcu_h);
    let left = col0 * l.interval * l.mcu_w;
    let width = ((col1 - col0) * l.interval * l.mcu_w).min(l.width - left);
    out[l.height_at..l.height_at + 2].copy_from_slice(&(height as u16).to_be_bytes());
    out[l.height_at + 2..l.height_at + 4].copy_from_slice(&(width as u16).to_be_bytes());
    for (k, i) in picked.enumerate() {
        if k > 0 {
            out.extend_from_slice(&[0xFF, 0xD0 + ((k - 1) % 8) as u8]);
        }
        let (from, to) = starts[i];
        out.extend_from_slice(&jpeg[from..to]);
    }
    out.extend_from_slice(&[0xFF, 0xD9]);
    Some(Slice {
        jpeg: out,
        y0: (first * l.mcu_h) as i32,
        x0: left as i32,
        width: width as i32,
    })
}

/// The headers up to the scan: a baseline, single-scan JPEG with a restart
/// interval that divides the MCU row.
fn layout(j: &[u8]) -> Option<Layout> {
    if j.get(..2)? != [0xFF, 0xD8] {
        return None;
    }
    let (mut at, mut sof, mut interval) = (2usize, None, None);
    loop {
        if *j.get(at)? != 0xFF {
            return None;
        }
        let marker = *j.get(at + 1)?;
        let len = usize::from(u16::from_be_bytes([*j.get(at + 2)?, *j.get(at + 3)?]));
        let body = j.get(at + 4..at + 2 + len)?;
        match marker {
            0xC0 | 0xC1 => sof = Some((at + 5, body)),
            0xC2..=0xCF if marker != 0xC4 && marker != 0xC8 && marker != 0xCC => return None,
            0xDD => interval = Some(u32::from(u16::from_be_bytes([*body.first()?, *body.get(1)?]))),
            0xDA => {
                let (height_at, sof) = sof?;
                let interval = interval.filter(|&i| i > 0)?;
                let (height, width) = (
                    u32::from(u16::from_be_bytes([sof[1], sof[2]])),
                    u32::from(u16::from_be_bytes([sof[3], sof[4]])),
                );
                let n = usize::from(sof[5]);
                let comps = sof.get(6..6 + 3 * n)?;
                // One scan with every component (not one scan per component).
                if usize::from(*body.first()?) != n {
                    return None;
                }
                // A single component's MCU is one 8x8 block whatever its sampling says.
                let (hmax, vmax) = if n == 1 {
                    (1, 1)
                } else {
                    (
                        comps.chunks(3).map(|c| u32::from(c[1] >> 4)).max()?,
                        comps.chunks(3).map(|c| u32::from(c[1] & 15)).max()?,
                    )
                };
                let mcus_per_row = width.div_ceil(8 * hmax);
                if height == 0 || n == 0 || mcus_per_row % interval != 0 {
                    return None;
                }
                return Some(Layout {
                    height_at,
                    height,
                    width,
                    mcu_w: 8 * hmax,
                    mcu_h: 8 * vmax,
                    mcus_per_row,
                    interval,
                    data_at: at + 2 + len,
                });
            }
            _ => {}
        }
        at += 2 + len;
    }
}

/// The first `need` restart intervals' entropy-coded bytes `[from, to)`,
/// from the scan at `data_at` (the RST markers between them left out).
/// `None` if a marker is out of sequence (data lost: the rows would be
/// wrong) or the data ends first.
fn interval_starts(j: &[u8], data_at: usize, need: usize) -> Option<Vec<(usize, usize)>> {
    let mut out = Vec::with_capacity(need);
    let mut from = data_at;
    let mut at = data_at;
    while out.len() < need {
        let k = at + memchr::memchr(0xFF, j.get(at..)?)?;
        match *j.get(k + 1)? {
            0x00 | 0xFF => at = k + 1,
            m @ 0xD0..=0xD7 => {
                if usize::from(m - 0xD0) != out.len() % 8 {
                    return None;
                }
                out.push((from, k));
                from = k + 2;
                at = from;
            }
            0xD9 => {
                out.push((from, k));
                return (out.len() == need).then_some(out);
            }
            _ => return None,
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::jpeg::JpegDecoder;
    use opencv::core::{Mat, Rect};
    use opencv::prelude::*;

    /// A noisy 4:2:0 frame with two markers, restart markers every `rst` MCUs (0: none).
    fn jpeg(w: i32, h: i32, rst: i32) -> Vec<u8> {
        crate::vision::bands::tests::jpeg_rst(w, h, rst)
    }

    #[test]
    fn a_slice_decodes_to_the_whole_frame_s_rows() {
        let (w, h) = (640, 480);
        let j = jpeg(w, h, w / 16);
        let mut dec = JpegDecoder::new().expect("decoder");
        let full = dec.decode(&j).expect("decodes");
        for (y0, y1) in [(0, 30), (101, 180), (200, 201), (440, 480)] {
            let s = slice_rows(&j, y0, y1).expect("sliceable");
            assert!(
                s.jpeg.len() < j.len() / 2,
                "rows {y0}..{y1}: {} of {} bytes",
                s.jpeg.len(),
                j.len()
            );
            let part = dec.decode(&s.jpeg).expect("the slice decodes");
            let rows = Rect::new(0, y0 - s.y0, w, y1 - y0);
            let got = Mat::roi(&part, rows).expect("roi").try_clone().expect("copy");
            let want = Mat::roi(&full, Rect::new(0, y0, w, y1 - y0))
                .expect("roi")
                .try_clone()
                .expect("copy");
            assert!(
                got.data_bytes().expect("bytes") == want.data_bytes().expect("bytes"),
                "rows {y0}..{y1}: the same pixels"
            );
        }
    }

    #[test]
    fn a_rect_slice_of_short_intervals_decodes_to_the_whole_frame_s_pixels() {
        let (w, h) = (640, 480);
        let mut dec = JpegDecoder::new().expect("decoder");
        // 4 MCUs per interval: 10 per row. And every row (1 per row): full width.
        for (rst, narrow) in [(4, true), (w / 16, false)] {
            let j = jpeg(w, h, rst);
            let full = dec.decode(&j).expect("decodes");
            for r in [
                Rect::new(203, 101, 41, 37),
                Rect::new(0, 0, 30, 20),
                Rect::new(600, 440, 40, 40),
            ] {
                let s = slice_rect(&j, r.y, r.y + r.height, r.x, r.x + r.width).expect("sliceable");
                let part = dec.decode(&s.jpeg).expect("the slice decodes");
                assert_eq!(part.cols() < w, narrow, "rst {rst}, {r:?}: {} columns", part.cols());
                let inner = Rect::new(r.x - s.x0, r.y - s.y0, r.width, r.height);
                let got = Mat::roi(&part, inner).expect("roi").try_clone().expect("copy");
                let want = Mat::roi(&full, r).expect("roi").try_clone().expect("copy");
                assert!(
                    got.data_bytes().expect("bytes") == want.data_bytes().expect("bytes"),
                    "rst {rst}, {r:?}: the same pixels"
                );
            }
        }
    }

    #[test]
    fn a_jpeg_without_restart_markers_or_with_an_interval_across_rows_is_not_sliced() {
        let (w, h) = (640, 480);
        assert!(slice_rows(&jpeg(w, h, 0), 100, 120).is_none());
        // 7 MCUs per interval does not divide a row of 40.
        assert!(slice_rows(&jpeg(w, h, 7), 100, 120).is_none());
        assert!(slice_rows(b"not a jpeg", 0, 10).is_none());
    }

    #[test]
    fn a_lost_restart_marker_refuses_the_slice_rather_than_shift_rows() {
        let (w, h) = (640, 480);
        let j = jpeg(w, h, w / 16);
        // Drop the third RST marker (FF D2): the strips after it would be off by one.
        let k = j.windows(2).position(|p| p == [0xFF, 0xD2]).expect("an RST2");
        let broken: Vec<u8> = j[..k].iter().chain(&j[k + 2..]).copied().collect();
        assert!(slice_rows(&broken, 0, 10).is_some(), "rows above the loss are fine");
        assert!(slice_rows(&broken, 300, 320).is_none());
    }
}
