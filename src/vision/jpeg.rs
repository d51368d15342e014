//! The one JPEG decoder of every path that sees the camera's JPEG: the live
//! stream ([`super::socket`]) and the replay of its recording
//! ([`super::source::VideoFile`]). One decoder on both sides is what makes a
//! replay reproduce the live `tracking.csv` exactly; FFmpeg's MJPEG decoder
//! differs in the last bit.
//!
//! It is libjpeg-turbo's TurboJPEG API (the `turbojpeg` crate, linked to the
//! system's libturbojpeg) with its defaults for decompression: the accurate
//! integer IDCT and smooth chroma upsampling. Called directly it decodes a
//! 1280x1024 frame about three times faster than OpenCV's `imdecode` over the
//! same library (`cargo bench --bench vision`).

use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
use opencv::imgcodecs;
use opencv::prelude::*;
use turbojpeg::{Decompressor, Image, PixelFormat};

/// A reusable decoder (one per thread).
#[derive(Debug)]
pub struct JpegDecoder {
    tj: Decompressor,
    /// Frames decoded despite a libjpeg warning (corrupt or cut-short data).
    damaged: u64,
}

/// A JPEG that does not decode.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    /// libjpeg-turbo refused it.
    #[error("not a decodable JPEG: {0}")]
    Decode(#[from] turbojpeg::Error),
    /// The data ends before the image's size is declared.
    #[error("not a decodable JPEG: no frame header (cut short?)")]
    NoImage,
    /// libjpeg refused it while decoding part of it ([`super::bands`]).
    #[error("not a decodable JPEG: {0}")]
    Partial(String),
    /// The image could not be allocated.
    #[error("allocating the image: {0}")]
    Image(#[from] opencv::Error),
}

impl JpegDecoder {
    /// A decoder.
    pub fn new() -> Result<Self, JpegError> {
        Ok(Self {
            tj: Decompressor::new()?,
            damaged: 0,
        })
    }

    /// Frames so far that decoded only with a warning (see [`JpegDecoder::decode`]).
    pub fn damaged(&self) -> u64 {
        self.damaged
    }

    /// Counts `warnings` of a partial decode ([`super::bands`]) as a damaged
    /// frame (warned of the first time, as [`JpegDecoder::decode`] does).
    pub fn count_damaged(&mut self, warnings: u32) {
        if warnings == 0 {
            return;
        }
        if self.damaged == 0 {
            tracing::warn!(
                warnings,
                "a camera frame decoded with libjpeg warnings (corrupt data); later ones are counted, not logged"
            );
        }
        self.damaged += 1;
    }

    /// Decodes `jpeg` at `1/denom` of its size (1, 2, 4 or 8) in the DCT
    /// domain (libjpeg-turbo's scaling; 1/8 uses the DC coefficients alone).
    pub fn decode_scaled(&mut self, jpeg: &[u8], denom: usize) -> Result<Mat, JpegError> {
        let h = self.tj.read_header(jpeg)?;
        if h.width == 0 || h.height == 0 {
            return Err(JpegError::NoImage);
        }
        let (w, ht) = (h.width.div_ceil(denom), h.height.div_ceil(denom));
        let mut image = Mat::new_rows_cols_with_default(ht as i32, w as i32, CV_8UC3, Scalar::all(0.0))?;
        let out = Image {
            pixels: image.data_bytes_mut()?,
            width: w,
            pitch: 3 * w,
            height: ht,
            format: PixelFormat::BGR,
        };
        match self.tj.decompress(jpeg, out) {
            Ok(()) => Ok(image),
            // A frame with a libjpeg warning: decoded tolerantly (and counted), then shrunk.
            Err(_) => {
                let whole = self.decode(jpeg)?;
                Ok(shrink(&whole, denom as i32)?)
            }
        }
    }

    /// Width and height of `jpeg` [px], from its headers alone.
    pub fn size(&mut self, jpeg: &[u8]) -> Result<(i32, i32), JpegError> {
        let h = self.tj.read_header(jpeg)?;
        if h.width == 0 || h.height == 0 {
            return Err(JpegError::NoImage);
        }
        Ok((
            i32::try_from(h.width).unwrap_or(i32::MAX),
            i32::try_from(h.height).unwrap_or(i32::MAX),
        ))
    }

    /// Decodes `jpeg` into a BGR image (grayscale JPEGs are expanded to BGR).
    ///
    /// TurboJPEG fails a frame on any libjpeg warning, such as the stray bytes
    /// some webcams put before a marker or data cut short. libjpeg itself
    /// decodes what it can of such a frame, so that frame goes through
    /// libjpeg (OpenCV's `imdecode`, the same library) and is counted in
    /// [`JpegDecoder::damaged`], with a warning the first time.
    pub fn decode(&mut self, jpeg: &[u8]) -> Result<Mat, JpegError> {
        let h = self.tj.read_header(jpeg)?;
        if h.width == 0 || h.height == 0 {
            return Err(JpegError::NoImage);
        }
        let (rows, cols) = (
            i32::try_from(h.height).unwrap_or(i32::MAX),
            i32::try_from(h.width).unwrap_or(i32::MAX),
        );
        let mut image = Mat::new_rows_cols_with_default(rows, cols, CV_8UC3, Scalar::all(0.0))?;
        let out = Image {
            pixels: image.data_bytes_mut()?,
            width: h.width,
            pitch: 3 * h.width,
            height: h.height,
            format: PixelFormat::BGR,
        };
        match self.tj.decompress(jpeg, out) {
            Ok(()) => Ok(image),
            Err(e) => {
                let tolerant = imgcodecs::imdecode(&Vector::<u8>::from_slice(jpeg), imgcodecs::IMREAD_COLOR)?;
                if tolerant.rows() != rows || tolerant.cols() != cols {
                    return Err(e.into());
                }
                if self.damaged == 0 {
                    tracing::warn!("a camera frame decoded with a warning ({e}); later ones are counted, not logged");
                }
                self.damaged += 1;
                Ok(tolerant)
            }
        }
    }
}

/// `m` shrunk `denom` times by area averaging (what a DCT-scaled decode
/// approximates, for frames that cannot have one).
pub(crate) fn shrink(m: &Mat, denom: i32) -> opencv::Result<Mat> {
    let mut out = Mat::default();
    let f = 1.0 / f64::from(denom);
    opencv::imgproc::resize(
        m,
        &mut out,
        opencv::core::Size::new(0, 0),
        f,
        f,
        opencv::imgproc::INTER_AREA,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Point;
    use opencv::imgproc;

    /// A scene with edges and colour: where two decoders would differ.
    fn scene() -> Mat {
        let mut img =
            Mat::new_rows_cols_with_default(96, 160, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0)).expect("mat");
        imgproc::circle(
            &mut img,
            Point::new(50, 40),
            17,
            Scalar::new(40.0, 35.0, 220.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )
        .expect("circle");
        imgproc::line(
            &mut img,
            Point::new(0, 90),
            Point::new(159, 5),
            Scalar::new(200.0, 220.0, 30.0, 0.0),
            3,
            imgproc::LINE_AA,
            0,
        )
        .expect("line");
        img
    }

    #[test]
    fn decodes_as_libjpeg_does_through_opencv() {
        let mut buf = Vector::<u8>::new();
        let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, 90]);
        imgcodecs::imencode(".jpg", &scene(), &mut buf, &params).expect("encode");
        let ours = JpegDecoder::new()
            .expect("decoder")
            .decode(buf.as_slice())
            .expect("decodes");
        let theirs = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR).expect("imdecode");
        assert_eq!((ours.rows(), ours.cols(), ours.typ()), (96, 160, CV_8UC3));
        // The same library with the same settings: the same pixels.
        assert!(ours.data_bytes().expect("bytes") == theirs.data_bytes().expect("bytes"));
    }

    #[test]
    fn a_broken_jpeg_is_an_error_not_an_image() {
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &scene(), &mut buf, &Vector::new()).expect("encode");
        let mut d = JpegDecoder::new().expect("decoder");
        assert!(
            matches!(d.decode(&buf.as_slice()[..40]), Err(JpegError::NoImage)),
            "cut in the headers"
        );
        assert!(d.decode(b"not a jpeg").is_err());
        // And the decoder still works after an error.
        assert!(d.decode(buf.as_slice()).is_ok());
        assert_eq!(d.damaged(), 0);
    }

    #[test]
    fn a_frame_cut_short_in_its_data_decodes_as_libjpeg_decodes_it_and_is_counted() {
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &scene(), &mut buf, &Vector::new()).expect("encode");
        let cut = &buf.as_slice()[..buf.len() * 2 / 3];
        let mut d = JpegDecoder::new().expect("decoder");
        let ours = d.decode(cut).expect("decodes what is there");
        let theirs = imgcodecs::imdecode(&Vector::<u8>::from_slice(cut), imgcodecs::IMREAD_COLOR).expect("imdecode");
        assert!(ours.data_bytes().expect("bytes") == theirs.data_bytes().expect("bytes"));
        assert_eq!(d.damaged(), 1);
    }
}
