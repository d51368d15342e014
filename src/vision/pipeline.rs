//! Reading beside tracking: a [`FrameSource`] adapter that reads frames on a
//! thread of its own and readies them (a JPEG's headers read; its pixels are
//! decoded by the tracker, only where it looks: [`super::pixels`]) on one or
//! more others, a few frames ahead of the consumer. What happens when the
//! consumer falls behind is the caller's choice ([`Backlog`]):
//! - [`Backlog::Shed`] (a live camera): frames beyond the queue are read but
//!   not decoded and dropped; their numbers are missing from the stream, so
//!   the capture records the gap, and the latency stays bounded;
//! - [`Backlog::Block`] (a recording, a lockstep dry-run): nothing is dropped;
//!   the reader waits.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::Arc;

use super::jpeg::JpegDecoder;
use super::source::{Fetched, Frame, FrameClock, FrameSource, SourceError};
use super::track::Lookahead;

/// What to do with frames while the consumer is behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backlog {
    /// Drop them undecoded (a live camera cannot wait).
    Shed,
    /// Wait for the consumer (every frame counts).
    Block,
}

/// Decoders for a recording: one per core (a replay has nothing else to run).
pub fn one_per_core() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

/// Opens the source on the reader thread.
pub type OpenSource = Box<dyn FnOnce() -> anyhow::Result<Box<dyn FrameSource>> + Send>;

/// A source read on one thread and decoded on others.
#[derive(Debug)]
pub struct Pipelined {
    /// One per decoder; frame `k` comes from `decoded[k % n]`.
    decoded: Vec<Receiver<Result<Frame, SourceError>>>,
    next: usize,
    queued: Arc<AtomicUsize>,
    shed: Arc<AtomicU64>,
    clock: FrameClock,
    len: Option<u64>,
}

impl Pipelined {
    /// Opens the source with `open` on a new reader thread, which hands the
    /// frames in turn to `decoders` decoding threads and keeps up to `depth`
    /// frames in flight. Errors of the open are returned here.
    /// With a `lookahead` from the tracker, each readier also decodes its
    /// frame's predicted regions ([`Lookahead`]).
    pub fn open(
        open: OpenSource,
        depth: usize,
        decoders: usize,
        backlog: Backlog,
        lookahead: Option<Lookahead>,
    ) -> anyhow::Result<Self> {
        let (depth, n) = (depth.max(1), decoders.max(1));
        let (mut to_decoders, mut decoded) = (Vec::new(), Vec::new());
        for i in 0..n {
            let (tx, rx) = mpsc::sync_channel(1);
            let (out_tx, out_rx) = mpsc::sync_channel(depth.div_ceil(n));
            let look = lookahead.clone();
            std::thread::Builder::new()
                .name(format!("decode-{i}"))
                .spawn(move || decode(&rx, &out_tx, look.as_ref()))?;
            to_decoders.push(tx);
            decoded.push(out_rx);
        }
        let (info_tx, info_rx) = mpsc::channel();
        let queued = Arc::new(AtomicUsize::new(0));
        let shed = Arc::new(AtomicU64::new(0));
        let (q, s) = (queued.clone(), shed.clone());
        std::thread::Builder::new().name("camera-read".into()).spawn(move || {
            let mut src = match open() {
                Ok(src) => src,
                Err(e) => {
                    let _ = info_tx.send(Err(e));
                    return;
                }
            };
            let _ = info_tx.send(Ok((src.clock(), src.len_hint())));
            read_ahead(src.as_mut(), &to_decoders, &q, &s, depth, backlog);
        })?;
        let (clock, len) = info_rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the camera's reader thread ended before opening it"))??;
        Ok(Self {
            decoded,
            next: 0,
            queued,
            shed,
            clock,
            len,
        })
    }

    /// As [`Pipelined::open`] for a source opened already.
    pub fn wrap<S: FrameSource + Send + 'static>(
        src: S,
        depth: usize,
        decoders: usize,
        backlog: Backlog,
        lookahead: Option<Lookahead>,
    ) -> anyhow::Result<Self> {
        Self::open(
            Box::new(move || Ok(Box::new(src) as Box<dyn FrameSource>)),
            depth,
            decoders,
            backlog,
            lookahead,
        )
    }

    /// Frames dropped undecoded so far ([`Backlog::Shed`]).
    pub fn shed(&self) -> u64 {
        self.shed.load(Ordering::SeqCst)
    }
}

impl FrameSource for Pipelined {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let from = &self.decoded[self.next % self.decoded.len()];
        match from.recv() {
            Ok(r) => {
                self.next += 1;
                self.queued.fetch_sub(1, Ordering::SeqCst);
                r.map(Some)
            }
            // The reader ended: the stream is over (its error, if any, came first).
            Err(_) => Ok(None),
        }
    }

    fn len_hint(&self) -> Option<u64> {
        self.len
    }

    fn clock(&self) -> FrameClock {
        self.clock
    }
}

/// The reader: frame `k` goes to decoder `k % n`, so the frames come out in order.
fn read_ahead(
    src: &mut dyn FrameSource,
    decoders: &[SyncSender<Result<Fetched, SourceError>>],
    queued: &AtomicUsize,
    shed: &AtomicU64,
    depth: usize,
    backlog: Backlog,
) {
    for k in 0.. {
        let to = &decoders[k % decoders.len()];
        while backlog == Backlog::Shed && queued.load(Ordering::SeqCst) >= depth {
            match src.skip_frame() {
                Ok(true) => {
                    shed.fetch_add(1, Ordering::SeqCst);
                }
                Ok(false) => return,
                Err(e) => {
                    queued.fetch_add(1, Ordering::SeqCst);
                    let _ = to.send(Err(e));
                    return;
                }
            }
        }
        let item = match src.fetch() {
            Ok(Some(f)) => Ok(f),
            Ok(None) => return,
            Err(e) => Err(e),
        };
        let last = item.is_err();
        queued.fetch_add(1, Ordering::SeqCst);
        if to.send(item).is_err() || last {
            return;
        }
    }
}

/// A readier: reads the headers of what is still encoded (and decodes the
/// regions `lookahead` predicts), passes the rest on.
fn decode(
    rx: &Receiver<Result<Fetched, SourceError>>,
    tx: &SyncSender<Result<Frame, SourceError>>,
    lookahead: Option<&Lookahead>,
) {
    // Made at the first JPEG: a source of decoded frames needs none.
    let mut jpeg: Option<JpegDecoder> = None;
    for item in rx {
        let out = item.and_then(|f| match (f, &mut jpeg) {
            (f, Some(d)) => f.into_frame(d),
            (Fetched::Frame(f), None) => Ok(f),
            (Fetched::Encoded(e), None) => match JpegDecoder::new() {
                Ok(d) => e.into_frame(jpeg.insert(d)),
                Err(source) => Err(e.error(source)),
            },
        });
        let out = out.map(|mut f| {
            if let (Some(l), Some(d)) = (lookahead, jpeg.as_mut()) {
                // A region that does not decode is decoded again, and its
                // error reported, by the tracker.
                let _ = f.pixels.prefetch(&l.rects_at(f.t_s), d);
            }
            f
        });
        if tx.send(out).is_err() {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::avi::AviWriter;
    use crate::vision::source::{EncodedFrame, VideoFile};
    use opencv::core::{Mat, Point, Scalar, Vector, CV_8UC3};
    use opencv::prelude::*;
    use opencv::{imgcodecs, imgproc};

    fn jpeg(k: usize) -> Vec<u8> {
        let mut img =
            Mat::new_rows_cols_with_default(64, 96, CV_8UC3, Scalar::new(20.0, 18.0, 16.0, 0.0)).expect("mat");
        let c = Point::new(10 + 3 * k as i32, 32);
        imgproc::circle(
            &mut img,
            c,
            8,
            Scalar::new(40.0, 35.0, 220.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )
        .expect("circle");
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", &img, &mut buf, &Vector::new()).expect("encode");
        buf.to_vec()
    }

    /// `n` JPEG frames, then optionally an error; counts the frames skipped.
    struct Jpegs {
        next: usize,
        n: usize,
        fail_after: bool,
        skipped: Arc<AtomicU64>,
    }

    impl FrameSource for Jpegs {
        fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
            let mut jpeg = JpegDecoder::new().expect("decoder");
            self.fetch()?.map(|f| f.into_frame(&mut jpeg)).transpose()
        }
        fn fetch(&mut self) -> Result<Option<Fetched>, SourceError> {
            if self.next == self.n {
                return if self.fail_after {
                    Err(SourceError::Open("the test's camera".into()))
                } else {
                    Ok(None)
                };
            }
            let k = self.next;
            self.next += 1;
            Ok(Some(Fetched::Encoded(EncodedFrame {
                jpeg: jpeg(k),
                index: k as u64,
                t_s: k as f64 / 60.0,
                truth: None,
                origin: "test".into(),
            })))
        }
        fn skip_frame(&mut self) -> Result<bool, SourceError> {
            let more = self.next < self.n;
            if more {
                self.next += 1;
                self.skipped.fetch_add(1, Ordering::SeqCst);
            }
            Ok(more)
        }
        fn len_hint(&self) -> Option<u64> {
            Some(self.n as u64)
        }
    }

    fn jpegs(n: usize, fail_after: bool) -> (Jpegs, Arc<AtomicU64>) {
        let skipped = Arc::new(AtomicU64::new(0));
        let src = Jpegs {
            next: 0,
            n,
            fail_after,
            skipped: skipped.clone(),
        };
        (src, skipped)
    }

    /// Every frame of `src`: number, time and decoded pixels.
    fn decoded(src: &mut dyn FrameSource) -> Vec<(u64, f64, Vec<u8>)> {
        let mut dec = JpegDecoder::new().expect("decoder");
        let mut out = Vec::new();
        while let Some(mut f) = src.next_frame().expect("frame") {
            let bytes = f
                .image(&mut dec)
                .expect("decodes")
                .data_bytes()
                .expect("bytes")
                .to_vec();
            out.push((f.index, f.t_s, bytes));
        }
        out
    }

    #[test]
    fn several_decoders_give_every_frame_in_order_as_one_thread_does() {
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("v.avi");
        let mut w = AviWriter::create(&path, 96, 64, 60.0).expect("create");
        for k in 0..25 {
            w.write_jpeg(&jpeg(k)).expect("write");
        }
        w.finish().expect("finish");
        let want = decoded(&mut VideoFile::open(&path, None).expect("open"));
        assert_eq!(want.len(), 25);
        let mut three =
            Pipelined::wrap(VideoFile::open(&path, None).expect("open"), 4, 3, Backlog::Block, None).expect("pipe");
        let got = decoded(&mut three);
        assert!(got == want, "the same frames, pixels and times, in the same order");
    }

    #[test]
    fn an_error_comes_after_the_frames_before_it_and_ends_the_stream() {
        let (src, _) = jpegs(7, true);
        let mut p = Pipelined::wrap(src, 3, 2, Backlog::Block, None).expect("pipe");
        for k in 0..7 {
            let f = p.next_frame().expect("a frame").expect("not the end");
            assert_eq!(f.index, k);
            assert!(f.pixels.jpeg_data().is_some(), "kept to be recorded");
        }
        assert!(p.next_frame().is_err(), "then the error");
        assert!(p.next_frame().expect("no more").is_none());
    }

    #[test]
    fn shedding_drops_frames_undecoded_while_the_consumer_is_behind_and_keeps_order() {
        let (src, skipped) = jpegs(200, false);
        let mut p = Pipelined::wrap(src, 3, 2, Backlog::Shed, None).expect("pipe");
        let first = p.next_frame().expect("frame").expect("first");
        // The consumer stalls; every frame is available at once, so the
        // reader fills the queue and sheds the rest.
        std::thread::sleep(std::time::Duration::from_millis(300));
        let mut indices = vec![first.index];
        while let Some(f) = p.next_frame().expect("frame") {
            indices.push(f.index);
        }
        let shed = p.shed();
        assert_eq!(
            shed,
            skipped.load(Ordering::SeqCst),
            "every shed frame was skipped, not decoded"
        );
        assert!(shed > 150, "shed {shed}");
        assert_eq!(indices.len() as u64 + shed, 200, "each frame either delivered or shed");
        assert!(indices.windows(2).all(|w| w[0] < w[1]), "in order: {indices:?}");
    }
}
