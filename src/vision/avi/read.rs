//! The MJPEG AVI reader: walks the RIFF chunks of a recording in order and
//! hands out each video frame's JPEG bytes, undecoded, so the caller decodes
//! them with the live path's decoder and can skip a frame without decoding it.
//!
//! It reads what the daemon writes and what FFmpeg, OpenCV and most cameras
//! write: one `RIFF AVI ` with a `hdrl` and a `movi` list, `rec ` sub-lists,
//! OpenDML `RIFF AVIX` extensions past 1 GiB, and `JUNK`/index chunks between
//! frames. It needs no index: a file cut short by a crash (sizes still zero,
//! no `idx1`) reads up to its last complete frame.

use std::fs::File;
use std::io::{self, BufReader, ErrorKind, Read};
use std::path::Path;

/// A frame chunk larger than this is a corrupt size field, not a frame.
const MAX_FRAME_BYTES: u32 = 64 << 20;

/// An MJPEG AVI open for reading, positioned at its next frame.
#[derive(Debug)]
pub struct MjpegAvi {
    path: String,
    r: BufReader<File>,
    /// The two-digit stream number of the video frames' chunk ids (`00dc`).
    stream: [u8; 2],
    fps: f64,
    frames: Option<u64>,
    size_px: (u32, u32),
    /// Frames handed out so far.
    read: u64,
}

/// A file that is not a readable MJPEG AVI.
#[derive(Debug, thiserror::Error)]
pub enum AviError {
    /// The OS failed to read it.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS's error.
        source: io::Error,
    },
    /// Its structure is not an AVI's.
    #[error("{path}: not an AVI file: {reason}")]
    NotAvi {
        /// The file.
        path: String,
        /// What was found instead.
        reason: String,
    },
    /// An AVI whose video is not Motion-JPEG (another reader may open it).
    #[error("{path}: the video stream is {codec:?}, not Motion-JPEG")]
    NotMjpeg {
        /// The file.
        path: String,
        /// The stream's codec fourcc.
        codec: String,
    },
    /// A frame chunk declares an impossible size.
    #[error("{path}: frame {frame} declares {bytes} bytes (more than {MAX_FRAME_BYTES}): the file is corrupt")]
    BadFrame {
        /// The file.
        path: String,
        /// Frame number.
        frame: u64,
        /// Declared size.
        bytes: u32,
    },
}

impl MjpegAvi {
    /// Opens `path` and reads its headers.
    pub fn open(path: &Path) -> Result<Self, AviError> {
        let name = path.display().to_string();
        let io_err = |source| AviError::Io {
            path: name.clone(),
            source,
        };
        let not_avi = |reason: &str| AviError::NotAvi {
            path: name.clone(),
            reason: reason.to_string(),
        };
        let mut r = BufReader::with_capacity(1 << 20, File::open(path).map_err(io_err)?);
        let mut head = [0u8; 12];
        read_exact_or_eof(&mut r, &mut head)
            .map_err(io_err)?
            .then_some(())
            .ok_or_else(|| not_avi("shorter than a RIFF header"))?;
        if &head[0..4] != b"RIFF" || &head[8..12] != b"AVI " {
            return Err(not_avi("no `RIFF AVI ` header"));
        }
        // The header list comes first; anything before it is skipped.
        let hdrl = loop {
            let (id, size) = chunk_header(&mut r)
                .map_err(io_err)?
                .ok_or_else(|| not_avi("no `hdrl` header list"))?;
            if &id == b"LIST" && size >= 4 {
                let mut body = vec![0u8; size as usize];
                r.read_exact(&mut body).map_err(io_err)?;
                if &body[0..4] == b"hdrl" {
                    break body;
                }
            } else {
                skip(&mut r, size).map_err(io_err)?;
            }
        };
        let h = parse_headers(&hdrl[4..]).map_err(|reason| not_avi(&reason))?;
        let codec = String::from_utf8_lossy(&h.codec).into_owned();
        if !codec.eq_ignore_ascii_case("mjpg") && !codec.eq_ignore_ascii_case("jpeg") {
            return Err(AviError::NotMjpeg { path: name, codec });
        }
        Ok(Self {
            path: name,
            r,
            stream: h.stream,
            fps: h.fps,
            frames: h.frames,
            size_px: h.size_px,
            read: 0,
        })
    }

    /// Frames per second the stream header declares (0 if it declares none).
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Frames the headers declare, if they do (zero in a file cut short).
    pub fn frame_count(&self) -> Option<u64> {
        self.frames
    }

    /// Width and height [px] the headers declare.
    pub fn size_px(&self) -> (u32, u32) {
        self.size_px
    }

    /// The next frame's JPEG bytes; `None` at the end. A last frame cut
    /// short (a crash while writing it) ends the stream with a warning.
    pub fn next_jpeg(&mut self) -> Result<Option<Vec<u8>>, AviError> {
        let io_err = |source| AviError::Io {
            path: self.path.clone(),
            source,
        };
        loop {
            let Some((id, size)) = chunk_header(&mut self.r).map_err(io_err)? else {
                return Ok(None);
            };
            match &id {
                b"RIFF" | b"LIST" => {
                    let mut kind = [0u8; 4];
                    if !read_exact_or_eof(&mut self.r, &mut kind).map_err(io_err)? {
                        return Ok(None);
                    }
                    // Lists of frames are entered (their sizes may still be zero
                    // after a crash); any other list is skipped.
                    if !matches!(&kind, b"AVI " | b"AVIX" | b"movi" | b"rec ") {
                        skip(&mut self.r, size.saturating_sub(4)).map_err(io_err)?;
                    }
                }
                [a, b, c, d] if [*a, *b] == self.stream && matches!([*c, *d], [b'd', b'c'] | [b'd', b'b']) => {
                    if size > MAX_FRAME_BYTES {
                        return Err(AviError::BadFrame {
                            path: self.path.clone(),
                            frame: self.read,
                            bytes: size,
                        });
                    }
                    let mut jpeg = vec![0u8; size as usize];
                    if !read_exact_or_eof(&mut self.r, &mut jpeg).map_err(io_err)? {
                        tracing::warn!(
                            "{}: frame {} is cut short (the recording ended while writing it); it is the end",
                            self.path,
                            self.read
                        );
                        return Ok(None);
                    }
                    skip(&mut self.r, size % 2).map_err(io_err)?;
                    // A zero-length chunk is a dropped frame: no image to give.
                    if size > 0 {
                        self.read += 1;
                        return Ok(Some(jpeg));
                    }
                }
                _ => skip(&mut self.r, size + size % 2).map_err(io_err)?,
            }
        }
    }
}

/// What the `hdrl` list says about the video stream.
#[derive(Debug)]
struct Headers {
    stream: [u8; 2],
    codec: [u8; 4],
    fps: f64,
    frames: Option<u64>,
    size_px: (u32, u32),
}

fn parse_headers(hdrl: &[u8]) -> Result<Headers, String> {
    let mut usec_per_frame = 0;
    let mut total = 0u32;
    let mut size_px = (0, 0);
    let mut video: Option<(usize, [u8; 4], f64, u32)> = None;
    let mut strl = 0;
    for (id, body) in chunks(hdrl) {
        match (&id, body.get(0..4)) {
            (b"avih", _) if body.len() >= 40 => {
                usec_per_frame = u32_at(body, 0);
                total = u32_at(body, 16);
                size_px = (u32_at(body, 32), u32_at(body, 36));
            }
            (b"LIST", Some(b"strl")) => {
                let mut strh: Option<&[u8]> = None;
                let mut strf: Option<&[u8]> = None;
                for (sid, sbody) in chunks(&body[4..]) {
                    match &sid {
                        b"strh" if sbody.len() >= 36 => strh = Some(sbody),
                        b"strf" => strf = Some(sbody),
                        _ => {}
                    }
                }
                if let (None, Some(h)) = (&video, strh) {
                    if &h[0..4] == b"vids" {
                        let (scale, rate) = (u32_at(h, 20), u32_at(h, 24));
                        let fps = if scale > 0 {
                            f64::from(rate) / f64::from(scale)
                        } else {
                            0.0
                        };
                        // The bitmap header's compression names the codec; the
                        // stream header's handler is the fallback.
                        let codec = strf
                            .filter(|f| f.len() >= 20)
                            .map_or([h[4], h[5], h[6], h[7]], |f| [f[16], f[17], f[18], f[19]]);
                        video = Some((strl, codec, fps, u32_at(h, 32)));
                    }
                }
                strl += 1;
            }
            (b"LIST", Some(b"odml")) => {
                for (sid, sbody) in chunks(&body[4..]) {
                    if &sid == b"dmlh" && sbody.len() >= 4 {
                        total = total.max(u32_at(sbody, 0));
                    }
                }
            }
            _ => {}
        }
    }
    let (index, codec, mut fps, length) = video.ok_or("no video stream in the headers")?;
    if index > 99 {
        return Err(format!("video stream number {index} is beyond 99"));
    }
    if fps <= 0.0 && usec_per_frame > 0 {
        fps = 1e6 / f64::from(usec_per_frame);
    }
    let frames = total.max(if length == u32::MAX { 0 } else { length });
    let digits = format!("{index:02}").into_bytes();
    Ok(Headers {
        stream: [digits[0], digits[1]],
        codec,
        fps,
        frames: (frames > 0).then_some(u64::from(frames)),
        size_px,
    })
}

/// The chunks of a list body, in order (a truncated last one is left out).
fn chunks(mut b: &[u8]) -> impl Iterator<Item = ([u8; 4], &[u8])> {
    std::iter::from_fn(move || {
        if b.len() < 8 {
            return None;
        }
        let id = [b[0], b[1], b[2], b[3]];
        let size = u32_at(b, 4) as usize;
        let body = b.get(8..8 + size)?;
        b = b.get(8 + size + size % 2..).unwrap_or(&[]);
        Some((id, body))
    })
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// The next chunk's id and size; `None` at the end of the file.
fn chunk_header(r: &mut impl Read) -> io::Result<Option<([u8; 4], u32)>> {
    let mut h = [0u8; 8];
    Ok(read_exact_or_eof(r, &mut h)?.then(|| ([h[0], h[1], h[2], h[3]], u32::from_le_bytes([h[4], h[5], h[6], h[7]]))))
}

/// Fills `buf`; `false` if the file ends first.
fn read_exact_or_eof(r: &mut impl Read, buf: &mut [u8]) -> io::Result<bool> {
    match r.read_exact(buf) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == ErrorKind::UnexpectedEof => Ok(false),
        Err(e) => Err(e),
    }
}

fn skip(r: &mut BufReader<File>, bytes: u32) -> io::Result<()> {
    r.seek_relative(i64::from(bytes))
}
