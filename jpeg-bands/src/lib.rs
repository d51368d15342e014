//! Partial JPEG decoding through the system's libjpeg-turbo (its libjpeg
//! API: `jpeg_crop_scanline`, `jpeg_skip_scanlines`), for a tracker that needs
//! only the pixels around its markers. TurboJPEG 2.1, the version Debian 12
//! ships, decodes whole frames only (its 3.0 API adds cropping); a C shim of
//! 90 lines against the packaged library is smaller than building
//! libjpeg-turbo 3 from source, and decodes with the very same library.
//!
//! One job, one function: [`decode_bands`]. Everything that chooses the bands
//! lives in tetherlab (`src/vision/bands.rs`).

use std::ffi::{c_char, c_int, c_uchar, c_ulong, CStr};

/// Rows `[y0, y1)` of the image.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Band {
    /// First row.
    pub y0: i32,
    /// One past the last row.
    pub y1: i32,
}

/// What a partial decode gives back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoded {
    /// First column decoded (libjpeg widens the range to iMCU boundaries) [px].
    pub x: i32,
    /// Columns decoded [px].
    pub width: i32,
    /// libjpeg's warnings (corrupt data it decoded anyway).
    pub warnings: u32,
}

/// A JPEG libjpeg refused, with its message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct JpegRefused(pub String);

extern "C" {
    fn tl_jpeg_decode_bands(
        jpeg: *const c_uchar,
        len: c_ulong,
        x: *mut c_int,
        w: *mut c_int,
        bands: *const Band,
        nbands: c_int,
        out: *mut c_uchar,
        stride: c_ulong,
        warnings: *mut c_int,
        err: *mut c_char,
        errlen: c_int,
    ) -> c_int;
}

/// Decodes `bands` (sorted by `y0`, not overlapping, inside the image) of
/// `jpeg`, columns `[x, x + width)` (widened to iMCU boundaries, see
/// [`Decoded`]), as BGR rows stacked band after band into `out`, `stride`
/// bytes apart. `out` must hold every band's rows; a crop wider than
/// `stride / 3` (after widening) is refused, not written past.
///
/// # Panics
/// If `out` is shorter than the bands' rows at `stride`, or a band is
/// reversed: the C side would write past it.
pub fn decode_bands(
    jpeg: &[u8],
    x: i32,
    width: i32,
    bands: &[Band],
    out: &mut [u8],
    stride: usize,
) -> Result<Decoded, JpegRefused> {
    let rows: usize = bands
        .iter()
        .map(|b| usize::try_from(b.y1 - b.y0).expect("a band's rows run downward"))
        .sum();
    assert!(out.len() >= rows * stride, "the output holds every band's rows");
    if x < 0 || width <= 0 {
        return Err(JpegRefused(format!(
            "columns [{x}, {x} + {width}): expected x >= 0 and width > 0"
        )));
    }
    let (mut x, mut w, mut warnings) = (x, width, 0);
    let mut err = [0 as c_char; 200];
    // SAFETY: every pointer is to a live buffer of the stated length; `out`
    // holds `rows` rows of `stride` bytes (asserted), the C side writes no
    // more, and no row wider than the image, which the caller's stride covers.
    let rc = unsafe {
        tl_jpeg_decode_bands(
            jpeg.as_ptr(),
            jpeg.len() as c_ulong,
            &mut x,
            &mut w,
            bands.as_ptr(),
            bands.len() as c_int,
            out.as_mut_ptr(),
            stride as c_ulong,
            &mut warnings,
            err.as_mut_ptr(),
            err.len() as c_int,
        )
    };
    if rc != 0 {
        // SAFETY: on failure the C side wrote a NUL-terminated message (`snprintf`).
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) };
        return Err(JpegRefused(msg.to_string_lossy().into_owned()));
    }
    Ok(Decoded {
        x,
        width: w,
        warnings: warnings.max(0) as u32,
    })
}
