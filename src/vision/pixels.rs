//! A frame's pixels as its camera gave them, decoded only where they are
//! looked at. A raw camera (or a file OpenCV decodes) gives an image; a JPEG
//! camera's frame stays JPEG until the tracker asks for the regions around
//! its markers ([`Pixels::regions`], decoded at full resolution in one pass,
//! see [`super::bands`]) or, to search for a lost marker, the whole frame
//! ([`Pixels::whole`], decoded once and kept).

use opencv::core::{Mat, Rect};
use opencv::prelude::*;

use super::bands;
use super::jpeg::{shrink, JpegDecoder, JpegError};

/// A frame's pixels (`'a`: a caller's image borrowed for one tracking).
#[derive(Debug)]
pub enum Pixels<'a> {
    /// Decoded (BGR).
    Image(Mat),
    /// Decoded (BGR), the caller's: [`super::track::Tracker::track_at`] tracks it without a copy.
    Borrowed(&'a Mat),
    /// The camera's JPEG, decoded on demand.
    Jpeg(JpegPixels),
}

/// A JPEG frame and what of it was decoded so far.
#[derive(Debug)]
pub struct JpegPixels {
    data: Vec<u8>,
    width: i32,
    height: i32,
    whole: Option<Mat>,
    /// Regions decoded ahead of the tracking ([`Pixels::prefetch`]).
    prefetched: Vec<(Rect, Mat)>,
}

impl Pixels<'_> {
    /// A JPEG frame of `width` × `height` px (from its header).
    pub fn jpeg(data: Vec<u8>, width: i32, height: i32) -> Self {
        Self::Jpeg(JpegPixels {
            data,
            width,
            height,
            whole: None,
            prefetched: Vec::new(),
        })
    }

    /// Decodes `rects` (clipped to the frame) now, in one pass, for
    /// [`Pixels::regions`] to serve later from them: a reader thread decodes
    /// a frame's predicted regions while the tracker works on the frame
    /// before ([`super::track::Lookahead`]). A decoded frame needs none.
    pub fn prefetch(&mut self, rects: &[Rect], dec: &mut JpegDecoder) -> Result<(), JpegError> {
        let (w, h) = self.size();
        let Self::Jpeg(j) = self else { return Ok(()) };
        let full = Rect::new(0, 0, w, h);
        let clipped: Vec<Rect> = rects
            .iter()
            .map(|&r| r & full)
            .filter(|r| r.width > 0 && r.height > 0)
            .collect();
        if clipped.is_empty() || j.whole.is_some() {
            return Ok(());
        }
        let (images, warnings) = bands::decode_regions(&j.data, w, h, &clipped)?;
        dec.count_damaged(warnings);
        j.prefetched.extend(clipped.into_iter().zip(images));
        Ok(())
    }

    /// Width and height [px].
    pub fn size(&self) -> (i32, i32) {
        match self {
            Self::Image(m) => (m.cols(), m.rows()),
            Self::Borrowed(m) => (m.cols(), m.rows()),
            Self::Jpeg(j) => (j.width, j.height),
        }
    }

    /// The whole frame at `1/denom` of its size (1, 2, 4 or 8): a JPEG
    /// decoded so in the DCT domain (or shrunk from its whole decode, if
    /// that was made), an image shrunk by area averaging.
    pub fn coarse(&mut self, denom: i32, dec: &mut JpegDecoder) -> Result<Mat, JpegError> {
        match self {
            Self::Jpeg(j) if j.whole.is_none() => dec.decode_scaled(&j.data, denom.max(1) as usize),
            _ => Ok(shrink(self.whole(dec)?, denom)?),
        }
    }

    /// Whether the whole frame was decoded (to search for a lost marker),
    /// as opposed to its regions only.
    pub fn decoded_whole(&self) -> bool {
        matches!(self, Self::Jpeg(j) if j.whole.is_some())
    }

    /// The camera's JPEG, if it sent one (recorded as is).
    pub fn jpeg_data(&self) -> Option<&[u8]> {
        match self {
            Self::Image(_) | Self::Borrowed(_) => None,
            Self::Jpeg(j) => Some(&j.data),
        }
    }

    /// The whole frame (decoded now if it was not, and kept).
    pub fn whole(&mut self, dec: &mut JpegDecoder) -> Result<&Mat, JpegError> {
        match self {
            Self::Image(m) => Ok(m),
            Self::Borrowed(m) => Ok(m),
            Self::Jpeg(j) => {
                let m = match j.whole.take() {
                    Some(m) => m,
                    None => dec.decode(&j.data)?,
                };
                Ok(j.whole.insert(m))
            }
        }
    }

    /// The pixels of `rects`, each clipped to the frame, with its clipped
    /// rectangle (empty where it lies outside). A JPEG not yet decoded whole
    /// is decoded only there, in one pass.
    pub fn regions(&mut self, rects: &[Rect], dec: &mut JpegDecoder) -> Result<Vec<(Rect, Mat)>, JpegError> {
        let (w, h) = self.size();
        let full = Rect::new(0, 0, w, h);
        let clipped: Vec<Rect> = rects.iter().map(|&r| r & full).collect();
        let images = match self {
            Self::Jpeg(j) if j.whole.is_none() => j.decode_regions(&clipped, dec)?,
            _ => {
                let whole = self.whole(dec)?;
                clipped
                    .iter()
                    .map(|&r| cut(whole, r))
                    .collect::<opencv::Result<Vec<_>>>()?
            }
        };
        Ok(clipped.into_iter().zip(images).collect())
    }
}

impl JpegPixels {
    /// `rects` (clipped): from the prefetched regions where one holds a
    /// rect whole, the others decoded now in one pass.
    fn decode_regions(&mut self, rects: &[Rect], dec: &mut JpegDecoder) -> Result<Vec<Mat>, JpegError> {
        let mut out: Vec<Option<Mat>> = Vec::with_capacity(rects.len());
        for &r in rects {
            let held = self
                .prefetched
                .iter()
                .find(|(p, _)| (*p & r) == r && r.width > 0 && r.height > 0);
            out.push(match held {
                Some((p, m)) => Some(cut(m, Rect::new(r.x - p.x, r.y - p.y, r.width, r.height))?),
                None => None,
            });
        }
        let missing: Vec<Rect> = rects
            .iter()
            .zip(&out)
            .filter(|(_, m)| m.is_none())
            .map(|(r, _)| *r)
            .collect();
        let mut decoded = if missing.iter().any(|r| r.width > 0 && r.height > 0) {
            let (images, warnings) = bands::decode_regions(&self.data, self.width, self.height, &missing)?;
            dec.count_damaged(warnings);
            images.into_iter()
        } else {
            missing.iter().map(|_| Mat::default()).collect::<Vec<_>>().into_iter()
        };
        Ok(out
            .into_iter()
            .map(|m| m.unwrap_or_else(|| decoded.next().unwrap_or_default()))
            .collect())
    }
}

/// `r` (inside `m`) of `m`, copied; empty for an empty `r`.
fn cut(m: &Mat, r: Rect) -> opencv::Result<Mat> {
    if r.width <= 0 || r.height <= 0 {
        return Ok(Mat::default());
    }
    Mat::roi(m, r)?.try_clone()
}
