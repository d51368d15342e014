//! A recording standing in for a live camera: its frames come at its own
//! frame rate in real time, stamped on the run's host clock as a live
//! camera's are ([`FrameClock::Host`]), and it plays again from the start
//! when it ends (a camera does not run out). So a camera the simulated rig
//! cannot render live (5 MP at 60 fps) can be tried live here: `dry-run
//! --camera-recording`. A frame is given out no sooner than its time; a
//! consumer that is behind sees the reader shed frames as with a camera.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::jpeg::JpegDecoder;
use super::source::{Fetched, Frame, FrameClock, FrameSource, SourceError, VideoFile};
use crate::clock::Clock;

/// A recording paced to real time.
#[derive(Debug)]
pub struct PacedRecording {
    path: PathBuf,
    file: VideoFile,
    clock: Clock,
    /// Host time [s] of the current pass's first frame, and that frame's recorded time.
    origin: Option<(f64, f64)>,
    /// Recorded time of the last frame given [s], and the frame period [s].
    last_s: f64,
    period_s: f64,
    /// The recording's first frame number, and the number the current pass's
    /// first frame gets: a camera numbers from 0, and on across passes (gaps
    /// in the recording stay gaps).
    first_index: Option<u64>,
    index_offset: u64,
    last_index: u64,
    /// Host time [s] the next pass starts at (one period after the last frame).
    pending_origin: Option<f64>,
    /// Reads a frame's headers ([`FrameSource::next_frame`]; a reader thread does it otherwise).
    jpeg: JpegDecoder,
}

impl PacedRecording {
    /// Opens `path` (with its `frame_times.csv` beside it, if any), paced on `clock`.
    pub fn open(path: &Path, clock: Clock) -> Result<Self, SourceError> {
        let file = VideoFile::open(path, None)?;
        let jpeg = JpegDecoder::new().map_err(|e| SourceError::Device {
            device: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let period_s = 1.0 / file.fps().max(1.0);
        Ok(Self {
            path: path.to_path_buf(),
            file,
            clock,
            origin: None,
            last_s: 0.0,
            period_s,
            first_index: None,
            index_offset: 0,
            last_index: 0,
            pending_origin: None,
            jpeg,
        })
    }

    /// The next frame, at its time: the recording's, played from the start again at its end.
    fn next_paced(&mut self) -> Result<Option<Fetched>, SourceError> {
        let mut fetched = match self.file.fetch()? {
            Some(f) => f,
            None => {
                // Play it again, one frame period after the last frame.
                self.file = VideoFile::open(&self.path, None)?;
                self.index_offset = self.last_index + 1;
                let resume_at = self.origin.map(|(h, t0)| h + (self.last_s - t0) + self.period_s);
                self.origin = None;
                match self.file.fetch()? {
                    Some(f) => {
                        self.pending_origin = resume_at;
                        f
                    }
                    None => return Ok(None),
                }
            }
        };
        let (index, t_rec) = match &fetched {
            Fetched::Frame(f) => (f.index, f.t_s),
            Fetched::Encoded(e) => (e.index, e.t_s),
        };
        let now = self.clock.now_s();
        let (h0, t0) = *self
            .origin
            .get_or_insert((self.pending_origin.take().unwrap_or(now), t_rec));
        let due = h0 + (t_rec - t0);
        if due > now {
            std::thread::sleep(Duration::from_secs_f64(due - now));
        }
        // Stamped when it was taken, as a camera stamps its exposure: a
        // reader that is late hands it on late, not later in time.
        let t_s = due;
        self.last_s = t_rec;
        let first = *self.first_index.get_or_insert(index);
        self.last_index = index.saturating_sub(first) + self.index_offset;
        match &mut fetched {
            Fetched::Frame(f) => (f.index, f.t_s) = (self.last_index, t_s),
            Fetched::Encoded(e) => (e.index, e.t_s) = (self.last_index, t_s),
        }
        Ok(Some(fetched))
    }
}

impl FrameSource for PacedRecording {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let fetched = self.next_paced()?;
        fetched.map(|f| f.into_frame(&mut self.jpeg)).transpose()
    }

    fn fetch(&mut self) -> Result<Option<Fetched>, SourceError> {
        self.next_paced()
    }

    fn skip_frame(&mut self) -> Result<bool, SourceError> {
        Ok(self.next_paced()?.is_some())
    }

    fn len_hint(&self) -> Option<u64> {
        None
    }

    fn clock(&self) -> FrameClock {
        FrameClock::Host
    }
}
