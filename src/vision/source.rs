//! Where frames come from: the hardware boundary for cameras. A recording
//! (any file or image sequence OpenCV opens) implements it here; a live
//! camera ([`super::live`]) and the simulator's stream ([`super::socket`])
//! implement the same trait.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::avi::{AviError, MjpegAvi};
use super::jpeg::{JpegDecoder, JpegError};
use super::pixels::Pixels;

/// What a simulated camera's frame shows, in truth (a real camera has none):
/// the state and where the markers are, in the table frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameTruth {
    /// L1 [m].
    pub l1_m: f64,
    /// th1, th2 [rad].
    pub theta_rad: [f64; 2],
    /// The climber's marker on the table [m].
    pub climber_m: [f64; 2],
    /// The subsatellite's marker on the table [m].
    pub sub_m: [f64; 2],
    /// Whether the climber, the subsatellite is in view (not occluded).
    pub visible: [bool; 2],
}

/// A frame and when it was taken.
#[derive(Debug)]
pub struct Frame {
    /// Its pixels: decoded, or the camera's JPEG (recorded as is, decoded
    /// only where the tracker looks).
    pub pixels: Pixels<'static>,
    /// Frame number in the recording (gaps mean dropped frames).
    pub index: u64,
    /// Time [s] on the source's [`FrameClock`].
    pub t_s: f64,
    /// What the frame shows, in truth: from a simulated camera only.
    pub truth: Option<FrameTruth>,
}

/// A frame as its camera encoded it, its headers not yet read (a reader
/// thread hands it on; [`super::pipeline::Pipelined`]).
#[derive(Debug)]
pub struct EncodedFrame {
    /// The JPEG.
    pub jpeg: Vec<u8>,
    /// As [`Frame::index`].
    pub index: u64,
    /// As [`Frame::t_s`].
    pub t_s: f64,
    /// As [`Frame::truth`].
    pub truth: Option<FrameTruth>,
    /// The source, for errors.
    pub origin: Arc<str>,
}

impl EncodedFrame {
    /// The frame, its size read from the JPEG's headers with `jpeg` (its
    /// pixels are decoded later, where they are needed).
    pub fn into_frame(self, jpeg: &mut JpegDecoder) -> Result<Frame, SourceError> {
        let (w, h) = jpeg.size(&self.jpeg).map_err(|e| self.error(e))?;
        Ok(Frame {
            pixels: Pixels::jpeg(self.jpeg, w, h),
            index: self.index,
            t_s: self.t_s,
            truth: self.truth,
        })
    }

    /// `source`, as this frame's decode error.
    pub fn error(&self, source: JpegError) -> SourceError {
        SourceError::Decode {
            path: self.origin.to_string(),
            frame: self.index,
            source,
        }
    }
}

impl Frame {
    /// The whole frame, decoded (with `jpeg` if it was still JPEG).
    pub fn image(&mut self, jpeg: &mut JpegDecoder) -> Result<&Mat, JpegError> {
        self.pixels.whole(jpeg)
    }
}

impl Fetched {
    /// The frame (its headers read with `jpeg` if it is still encoded).
    pub fn into_frame(self, jpeg: &mut JpegDecoder) -> Result<Frame, SourceError> {
        match self {
            Self::Frame(f) => Ok(f),
            Self::Encoded(e) => e.into_frame(jpeg),
        }
    }
}

/// What a source read: a frame, or one still encoded.
#[derive(Debug)]
pub enum Fetched {
    /// Decoded already.
    Frame(Frame),
    /// Still JPEG.
    Encoded(EncodedFrame),
}

/// Which clock a source stamps its frames with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameClock {
    /// The recording's own times (a file: `frame_times.csv` or the container).
    Recording,
    /// Host seconds since the epoch the source was opened with (a live camera).
    Host,
    /// Seconds on the motion controller's clock (a camera triggered by it; the simulator).
    Mcu,
}

/// A source of frames.
pub trait FrameSource {
    /// The next frame, or `None` at the end.
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError>;
    /// Frames expected in total, if known (for progress).
    fn len_hint(&self) -> Option<u64>;
    /// Reads past the next frame without decoding it (shedding load);
    /// `false` at the end. The default decodes and drops it.
    fn skip_frame(&mut self) -> Result<bool, SourceError> {
        Ok(self.next_frame()?.is_some())
    }
    /// The next frame, left encoded where the source can (so that the
    /// caller decodes it, on any thread); `None` at the end. The default decodes.
    fn fetch(&mut self) -> Result<Option<Fetched>, SourceError> {
        Ok(self.next_frame()?.map(Fetched::Frame))
    }
    /// The clock of [`Frame::t_s`].
    fn clock(&self) -> FrameClock {
        FrameClock::Recording
    }
}

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// OpenCV could not open it.
    #[error("cannot open video {0}: OpenCV found no readable stream")]
    Open(String),
    /// The timestamps sidecar is malformed.
    #[error("{path}:{line}: {reason}")]
    Timestamps {
        /// The CSV.
        path: String,
        /// Line (1 = header).
        line: u64,
        /// Why.
        reason: String,
    },
    /// A live device failed or cannot be opened.
    #[error("camera {device}: {reason}")]
    Device {
        /// Index, path, URL or socket.
        device: String,
        /// Why.
        reason: String,
    },
    /// An MJPEG AVI that cannot be read.
    #[error(transparent)]
    Avi(#[from] AviError),
    /// A frame that does not decode.
    #[error("{path}: frame {frame}: {source}")]
    Decode {
        /// The video or stream.
        path: String,
        /// Frame number.
        frame: u64,
        /// The decoder's error.
        source: JpegError,
    },
    /// OpenCV failed while reading.
    #[error("reading {path}: {source}")]
    Read {
        /// The video.
        path: String,
        /// OpenCV's error.
        source: opencv::Error,
    },
}

/// Where a recording's frame times come from.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FrameTimes {
    /// A `frame,t_s` file, written as the frames were taken.
    File {
        /// The file.
        path: String,
    },
    /// The container's own timestamps.
    Container,
    /// Guessed: frame number over the declared rate (an image sequence, or a
    /// recording without its times). Angles are right; rates and times may not be.
    Guessed {
        /// The rate assumed [frames/s].
        fps: f64,
    },
}

impl FrameTimes {
    /// Whether the times are a guess.
    pub fn guessed(&self) -> bool {
        matches!(self, Self::Guessed { .. })
    }
}

/// A video file (MJPG AVI, MP4, an image sequence pattern such as `img_%04d.png`).
#[derive(Debug)]
pub struct VideoFile {
    path: Arc<str>,
    frame_times: FrameTimes,
    reader: Reader,
    /// Decodes the frames of an MJPEG AVI read by [`VideoFile::next_frame`].
    jpeg: JpegDecoder,
    times: Option<Vec<(u64, f64)>>,
    fps: f64,
    read: u64,
    count: Option<u64>,
}

/// Who reads the file.
#[derive(Debug)]
enum Reader {
    /// An MJPEG AVI: its JPEG frames, decoded as the live path decodes them.
    Mjpeg(MjpegAvi),
    /// Anything else OpenCV (FFmpeg) opens.
    OpenCv(VideoCapture),
}

impl VideoFile {
    /// Opens `path`; timestamps from `timestamps` (a `frame,t_s` CSV), else
    /// from `frame_times.csv` beside the video if present, else the container.
    pub fn open(path: &Path, timestamps: Option<&Path>) -> Result<Self, SourceError> {
        let name = path.display().to_string();
        // An MJPEG AVI (every run's recording) is read chunk by chunk and its
        // frames decoded with the live stream's decoder, so that a replay sees
        // exactly the images the live tracker saw, and fast. Anything else goes
        // to OpenCV.
        let is_avi = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("avi"));
        let mjpeg = match is_avi.then(|| MjpegAvi::open(path)) {
            Some(Ok(avi)) => Some(avi),
            Some(Err(AviError::NotMjpeg { .. })) | None => None,
            Some(Err(e)) => return Err(e.into()),
        };
        let jpeg = JpegDecoder::new().map_err(|e| SourceError::Decode {
            path: name.clone(),
            frame: 0,
            source: e,
        })?;
        let (reader, fps, count) = match mjpeg {
            Some(avi) => {
                let (fps, count) = (avi.fps(), avi.frame_count());
                (Reader::Mjpeg(avi), fps, count)
            }
            None => {
                let cap = VideoCapture::from_file(&name, videoio::CAP_ANY).map_err(|e| SourceError::Read {
                    path: name.clone(),
                    source: e,
                })?;
                if !cap.is_opened().unwrap_or(false) {
                    return Err(SourceError::Open(name));
                }
                let fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
                let count = cap
                    .get(videoio::CAP_PROP_FRAME_COUNT)
                    .ok()
                    .filter(|c| *c > 0.0)
                    .map(|c| c as u64);
                (Reader::OpenCv(cap), fps, count)
            }
        };
        let sidecar: Option<PathBuf> = timestamps.map(Path::to_path_buf).or_else(|| {
            let p = path.with_file_name("frame_times.csv");
            p.exists().then_some(p)
        });
        let times = sidecar.as_deref().map(read_times).transpose()?;
        let frame_times = match (&sidecar, &reader) {
            (Some(p), _) => FrameTimes::File {
                path: p.display().to_string(),
            },
            // An image sequence, or an AVI (its times are its declared rate).
            (None, Reader::OpenCv(_)) if !name.contains('%') => FrameTimes::Container,
            (None, _) => FrameTimes::Guessed { fps },
        };
        Ok(Self {
            frame_times,
            path: name.into(),
            reader,
            jpeg,
            times,
            fps,
            read: 0,
            count,
        })
    }

    /// Frames per second the container declares (0 if unknown).
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// Where the frame times come from.
    pub fn frame_times(&self) -> &FrameTimes {
        &self.frame_times
    }

    /// The next frame, a JPEG left encoded; `None` at the end.
    fn read_next(&mut self) -> Result<Option<Fetched>, SourceError> {
        let fetched = match &mut self.reader {
            Reader::Mjpeg(avi) => {
                let Some(jpeg) = avi.next_jpeg()? else {
                    return Ok(None);
                };
                let (index, t_s) = self.stamp(self.read)?;
                Fetched::Encoded(EncodedFrame {
                    jpeg,
                    index,
                    t_s,
                    truth: None,
                    origin: self.path.clone(),
                })
            }
            Reader::OpenCv(cap) => {
                let mut image = Mat::default();
                let ok = cap.read(&mut image).map_err(|e| SourceError::Read {
                    path: self.path.to_string(),
                    source: e,
                })?;
                if !ok || image.empty() {
                    return Ok(None);
                }
                let (index, t_s) = self.stamp(self.read)?;
                Fetched::Frame(Frame {
                    pixels: Pixels::Image(image),
                    index,
                    t_s,
                    truth: None,
                })
            }
        };
        self.read += 1;
        Ok(Some(fetched))
    }

    /// The recording's number and time [s] of the frame read `k`-th.
    fn stamp(&self, k: u64) -> Result<(u64, f64), SourceError> {
        match &self.times {
            Some(t) => t.get(k as usize).copied().ok_or_else(|| SourceError::Timestamps {
                path: self.path.to_string(),
                line: 0,
                reason: format!("the video has more frames than the timestamps ({})", t.len()),
            }),
            None => {
                let ms = match &self.reader {
                    Reader::OpenCv(cap) => cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0),
                    Reader::Mjpeg(_) => 0.0,
                };
                let t = if ms > 0.0 || k == 0 {
                    ms / 1000.0
                } else {
                    k as f64 / self.fps.max(1e-9)
                };
                Ok((k, t))
            }
        }
    }
}

impl FrameSource for VideoFile {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        self.read_next()?.map(|f| f.into_frame(&mut self.jpeg)).transpose()
    }

    fn fetch(&mut self) -> Result<Option<Fetched>, SourceError> {
        self.read_next()
    }

    fn skip_frame(&mut self) -> Result<bool, SourceError> {
        let more = match &mut self.reader {
            Reader::Mjpeg(avi) => avi.next_jpeg()?.is_some(),
            Reader::OpenCv(cap) => cap.grab().map_err(|e| SourceError::Read {
                path: self.path.to_string(),
                source: e,
            })?,
        };
        self.read += u64::from(more);
        Ok(more)
    }

    fn len_hint(&self) -> Option<u64> {
        self.times.as_ref().map(|t| t.len() as u64).or(self.count)
    }
}

fn read_times(path: &Path) -> Result<Vec<(u64, f64)>, SourceError> {
    let name = path.display().to_string();
    let bad = |line: u64, reason: String| SourceError::Timestamps {
        path: name.clone(),
        line,
        reason,
    };
    let mut rdr = csv::Reader::from_path(path).map_err(|e| bad(0, e.to_string()))?;
    let header = rdr.headers().map_err(|e| bad(1, e.to_string()))?.clone();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| h == n)
            .ok_or_else(|| bad(1, format!("missing column `{n}`")))
    };
    let (i_frame, i_t) = (col("frame")?, col("t_s")?);
    let mut out: Vec<(u64, f64)> = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| bad(0, e.to_string()))?;
        let line = rec.position().map_or(0, |p| p.line());
        let frame: u64 = rec
            .get(i_frame)
            .unwrap_or("")
            .parse()
            .map_err(|_| bad(line, "`frame` is not a whole number".into()))?;
        let t: f64 = rec
            .get(i_t)
            .unwrap_or("")
            .parse()
            .map_err(|_| bad(line, "`t_s` is not a number".into()))?;
        if !t.is_finite() || out.last().is_some_and(|&(f, p)| frame <= f || t <= p) {
            return Err(bad(line, "frames and times must increase".into()));
        }
        out.push((frame, t));
    }
    Ok(out)
}
