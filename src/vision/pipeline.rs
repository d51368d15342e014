//! Decode beside tracking: a [`FrameSource`] adapter that reads and decodes
//! frames on a thread of its own, a few frames ahead of the consumer, so a
//! camera's decode and the tracker use both cores. What happens when the
//! consumer falls behind is the caller's choice ([`Backlog`]):
//! - [`Backlog::Shed`] (a live camera): frames beyond the queue are read but
//!   not decoded and dropped; their numbers are missing from the stream, so
//!   the capture records the gap, and the latency stays bounded;
//! - [`Backlog::Block`] (a recording, a lockstep dry-run): nothing is dropped;
//!   the reader waits.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::Arc;

use super::source::{Frame, FrameClock, FrameSource, SourceError};

/// What to do with frames while the consumer is behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backlog {
    /// Drop them undecoded (a live camera cannot wait).
    Shed,
    /// Wait for the consumer (every frame counts).
    Block,
}

/// Opens the source on the reader thread.
pub type OpenSource = Box<dyn FnOnce() -> anyhow::Result<Box<dyn FrameSource>> + Send>;

/// A source read and decoded on its own thread.
#[derive(Debug)]
pub struct Pipelined {
    rx: Receiver<Result<Frame, SourceError>>,
    queued: Arc<AtomicUsize>,
    shed: Arc<AtomicU64>,
    clock: FrameClock,
    len: Option<u64>,
}

impl Pipelined {
    /// Opens the source with `open` on a new thread that keeps up to `depth`
    /// decoded frames ready. Errors of the open are returned here.
    pub fn open(open: OpenSource, depth: usize, backlog: Backlog) -> anyhow::Result<Self> {
        let depth = depth.max(1);
        let (tx, rx) = mpsc::sync_channel(depth + 1);
        let (info_tx, info_rx) = mpsc::channel();
        let queued = Arc::new(AtomicUsize::new(0));
        let shed = Arc::new(AtomicU64::new(0));
        let (q, s) = (queued.clone(), shed.clone());
        std::thread::Builder::new().name("decode".into()).spawn(move || {
            let mut src = match open() {
                Ok(src) => src,
                Err(e) => {
                    let _ = info_tx.send(Err(e));
                    return;
                }
            };
            let _ = info_tx.send(Ok((src.clock(), src.len_hint())));
            read_ahead(src.as_mut(), &tx, &q, &s, depth, backlog);
        })?;
        let (clock, len) = info_rx
            .recv()
            .map_err(|_| anyhow::anyhow!("the camera's reader thread ended before opening it"))??;
        Ok(Self {
            rx,
            queued,
            shed,
            clock,
            len,
        })
    }

    /// As [`Pipelined::open`] for a source opened already.
    pub fn wrap<S: FrameSource + Send + 'static>(src: S, depth: usize, backlog: Backlog) -> anyhow::Result<Self> {
        Self::open(
            Box::new(move || Ok(Box::new(src) as Box<dyn FrameSource>)),
            depth,
            backlog,
        )
    }

    /// Frames dropped undecoded so far ([`Backlog::Shed`]).
    pub fn shed(&self) -> u64 {
        self.shed.load(Ordering::SeqCst)
    }
}

impl FrameSource for Pipelined {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        match self.rx.recv() {
            Ok(r) => {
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

fn read_ahead(
    src: &mut dyn FrameSource,
    tx: &SyncSender<Result<Frame, SourceError>>,
    queued: &AtomicUsize,
    shed: &AtomicU64,
    depth: usize,
    backlog: Backlog,
) {
    loop {
        if backlog == Backlog::Shed && queued.load(Ordering::SeqCst) >= depth {
            match src.skip_frame() {
                Ok(true) => {
                    shed.fetch_add(1, Ordering::SeqCst);
                    continue;
                }
                Ok(false) => return,
                Err(e) => {
                    queued.fetch_add(1, Ordering::SeqCst);
                    let _ = tx.send(Err(e));
                    return;
                }
            }
        }
        let item = match src.next_frame() {
            Ok(Some(f)) => Ok(f),
            Ok(None) => return,
            Err(e) => Err(e),
        };
        let last = item.is_err();
        queued.fetch_add(1, Ordering::SeqCst);
        if tx.send(item).is_err() || last {
            return;
        }
    }
}
