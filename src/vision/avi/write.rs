//! The MJPEG AVI writer: it stores JPEG frames as they are (pass-through,
//! no re-encoding). Each frame is flushed as it is written; the header sizes
//! and the `idx1` index are completed by [`AviWriter::finish`], and a file cut
//! short by a crash is still readable, by [`super::MjpegAvi`] and by
//! FFmpeg-based players.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::Path;

/// Offset of the `movi` fourcc: index offsets count from here.
const MOVI_AT: u64 = 220;
/// Offsets of the fields patched at the end.
const RIFF_SIZE_AT: u64 = 4;
const TOTAL_FRAMES_AT: u64 = 48;
const STREAM_LENGTH_AT: u64 = 140;
const MOVI_SIZE_AT: u64 = 216;

/// An open MJPEG AVI.
#[derive(Debug)]
pub struct AviWriter {
    out: BufWriter<File>,
    index: Vec<(u32, u32)>,
    pos: u64,
}

impl AviWriter {
    /// Creates `path` for `width` x `height` frames at `fps`.
    pub fn create(path: &Path, width: u32, height: u32, fps: f64) -> std::io::Result<Self> {
        let mut h = Vec::with_capacity(MOVI_AT as usize + 4);
        let u32le = |h: &mut Vec<u8>, v: u32| h.extend_from_slice(&v.to_le_bytes());
        h.extend_from_slice(b"RIFF");
        u32le(&mut h, 0);
        h.extend_from_slice(b"AVI LIST");
        u32le(&mut h, 192);
        h.extend_from_slice(b"hdrlavih");
        u32le(&mut h, 56);
        let rate = (fps * 1000.0).round() as u32;
        for v in [
            (1e6 / fps).round() as u32, // microseconds per frame
            0,
            0,
            0x10, // AVIF_HASINDEX
            0,    // total frames (patched)
            0,
            1, // streams
            width * height * 3,
            width,
            height,
            0,
            0,
            0,
            0,
        ] {
            u32le(&mut h, v);
        }
        h.extend_from_slice(b"LIST");
        u32le(&mut h, 116);
        h.extend_from_slice(b"strlstrh");
        u32le(&mut h, 56);
        h.extend_from_slice(b"vidsMJPG");
        for v in [0, 0, 0, 1000, rate, 0, 0, width * height * 3, u32::MAX, 0] {
            u32le(&mut h, v);
        }
        for v in [0u16, 0, width as u16, height as u16] {
            h.extend_from_slice(&v.to_le_bytes());
        }
        h.extend_from_slice(b"strf");
        u32le(&mut h, 40);
        u32le(&mut h, 40);
        u32le(&mut h, width);
        u32le(&mut h, height);
        h.extend_from_slice(&1u16.to_le_bytes());
        h.extend_from_slice(&24u16.to_le_bytes());
        h.extend_from_slice(b"MJPG");
        for v in [width * height * 3, 0, 0, 0, 0] {
            u32le(&mut h, v);
        }
        h.extend_from_slice(b"LIST");
        u32le(&mut h, 4);
        h.extend_from_slice(b"movi");
        debug_assert_eq!(h.len() as u64, MOVI_AT + 4);
        let mut out = BufWriter::new(File::create(path)?);
        out.write_all(&h)?;
        out.flush()?;
        Ok(Self {
            out,
            index: Vec::new(),
            pos: MOVI_AT + 4,
        })
    }

    /// Appends one JPEG frame and flushes it to the file.
    pub fn write_jpeg(&mut self, jpeg: &[u8]) -> std::io::Result<()> {
        let len = u32::try_from(jpeg.len()).map_err(|_| std::io::Error::other("frame over 4 GiB"))?;
        self.index.push(((self.pos - MOVI_AT) as u32, len));
        self.out.write_all(b"00dc")?;
        self.out.write_all(&len.to_le_bytes())?;
        self.out.write_all(jpeg)?;
        if len % 2 == 1 {
            self.out.write_all(&[0])?;
        }
        self.pos += 8 + u64::from(len) + u64::from(len % 2);
        self.out.flush()
    }

    /// Frames written.
    pub fn frames(&self) -> usize {
        self.index.len()
    }

    /// Writes the index and the final sizes.
    pub fn finish(mut self) -> std::io::Result<()> {
        let movi_size = (self.pos - MOVI_AT) as u32;
        self.out.write_all(b"idx1")?;
        self.out.write_all(&(16 * self.index.len() as u32).to_le_bytes())?;
        for &(off, len) in &self.index {
            self.out.write_all(b"00dc")?;
            for v in [0x10u32, off, len] {
                self.out.write_all(&v.to_le_bytes())?;
            }
        }
        let end = self.pos + 8 + 16 * self.index.len() as u64;
        let n = self.index.len() as u32;
        for (at, v) in [
            (RIFF_SIZE_AT, (end - 8) as u32),
            (TOTAL_FRAMES_AT, n),
            (STREAM_LENGTH_AT, n),
            (MOVI_SIZE_AT, movi_size),
        ] {
            self.out.seek(SeekFrom::Start(at))?;
            self.out.write_all(&v.to_le_bytes())?;
        }
        self.out.flush()
    }
}
