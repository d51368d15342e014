//! A live camera through OpenCV's VideoCapture: a V4L2 index (`/dev/videoN`)
//! or a path / URL OpenCV opens (a network MJPEG stream). Frames are stamped
//! with host time when the read returns, as the driver gives no exposure time.

use crate::clock::Clock;

use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};

use super::pixels::Pixels;
use super::source::{Frame, FrameClock, FrameSource, SourceError};

/// An open camera.
#[derive(Debug)]
pub struct LiveCamera {
    name: String,
    cap: VideoCapture,
    clock: Clock,
    read: u64,
}

impl LiveCamera {
    /// Opens device `index` or `path` at the requested size and rate;
    /// frame times are host seconds on `clock` (the run's).
    pub fn open(
        device: Result<u32, &str>,
        width_px: u32,
        height_px: u32,
        fps: f64,
        clock: Clock,
    ) -> Result<Self, SourceError> {
        let (name, cap) = match device {
            Ok(i) => (format!("index {i}"), VideoCapture::new(i as i32, videoio::CAP_ANY)),
            Err(p) => (p.to_string(), VideoCapture::from_file(p, videoio::CAP_ANY)),
        };
        let fail = |reason: String| SourceError::Device {
            device: name.clone(),
            reason,
        };
        let mut cap = cap.map_err(|e| fail(e.to_string()))?;
        if !cap.is_opened().unwrap_or(false) {
            return Err(fail("OpenCV cannot open it".into()));
        }
        for (prop, v) in [
            (videoio::CAP_PROP_FRAME_WIDTH, f64::from(width_px)),
            (videoio::CAP_PROP_FRAME_HEIGHT, f64::from(height_px)),
            (videoio::CAP_PROP_FPS, fps),
        ] {
            cap.set(prop, v).map_err(|e| fail(e.to_string()))?;
        }
        Ok(Self {
            name,
            cap,
            clock,
            read: 0,
        })
    }
}

impl FrameSource for LiveCamera {
    fn skip_frame(&mut self) -> Result<bool, SourceError> {
        // Grab without retrieving: the driver's frame is dropped undecoded.
        let ok = self.cap.grab().map_err(|e| SourceError::Read {
            path: self.name.clone(),
            source: e,
        })?;
        self.read += u64::from(ok);
        Ok(ok)
    }

    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let err = |e| SourceError::Read {
            path: self.name.clone(),
            source: e,
        };
        // Stamped when the driver hands the frame over, before it is decoded.
        if !self.cap.grab().map_err(err)? {
            return Ok(None);
        }
        let t_s = self.clock.now_s();
        let mut image = Mat::default();
        let ok = self.cap.retrieve(&mut image, 0).map_err(|e| SourceError::Read {
            path: self.name.clone(),
            source: e,
        })?;
        if !ok || image.empty() {
            return Ok(None);
        }
        self.read += 1;
        Ok(Some(Frame {
            pixels: Pixels::Image(image),
            index: self.read - 1,
            t_s,
            truth: None,
        }))
    }

    fn len_hint(&self) -> Option<u64> {
        None
    }

    fn clock(&self) -> FrameClock {
        FrameClock::Host
    }
}
