//! The rig's serial device: the protocol's framing and link layer on a
//! dedicated I/O thread (the serialport crate is blocking), with tokio
//! channels to the async side. The thread resets the link when it opens
//! (spec section 3.1), sends at most the MCU's advertised receive window,
//! sends heartbeats by itself, and treats `Ok(0)`, BrokenPipe, EIO and a
//! dead link (no acks) as a disconnect and a link-reset frame from the MCU
//! as its reboot.

use std::collections::VecDeque;
use std::io::ErrorKind;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use firmware_protocol::frame::{encode_reset, Decoder};
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, HostMessage, McuMessage};
use firmware_protocol::MAX_FRAME;
use tokio::sync::mpsc;

use super::health::LinkHealth;
use super::{LinkError, MotionLink};
use crate::clock::{Clock, WallClock};
use crate::realtime::lateness::PassTimer;

/// Host silence after which the I/O thread sends a `Heartbeat`. Well inside
/// the MCU's 250 ms watchdog: a host stalled for 200 ms (the stall budget,
/// `session::HOST_STALL_BUDGET_S`) is silent for at most 220 ms.
const HEARTBEAT_EVERY: Duration = Duration::from_millis(20);

/// The largest MCU receive window the host can use (the protocol allows < 128).
const MAX_HOST_WINDOW: usize = 64;

/// The sections of one pass of the I/O thread, timed to explain a late one.
const SECTIONS: [&str; 5] = ["outgoing", "heartbeat", "backlog", "poll", "read"];

/// What the I/O thread reports.
#[derive(Debug)]
enum Event {
    Message(McuMessage, f64),
    Closed(LinkError),
}

/// A real serial device speaking the protocol.
#[derive(Debug)]
pub struct SerialLink {
    tx: mpsc::Sender<HostMessage>,
    rx: mpsc::UnboundedReceiver<Event>,
    closed: Option<LinkError>,
    clock: Clock,
    health: Arc<LinkHealth>,
}

impl SerialLink {
    /// Opens `path` (exclusively) at the default 250000 baud and starts the I/O thread.
    pub fn open(path: &Path) -> Result<Self, LinkError> {
        Self::open_at(path, 250_000)
    }

    /// As [`SerialLink::open`] at `baud` (8N1), arrivals on a wall clock from now.
    pub fn open_at(path: &Path, baud: u32) -> Result<Self, LinkError> {
        Self::open_with(path, baud, WallClock::shared())
    }

    /// As [`SerialLink::open_at`], arrivals stamped on `clock` (the session's).
    /// The link's own timing (heartbeats, retransmissions) stays on the wall
    /// clock: that is the wire's time, and the MCU's watchdog counts it.
    pub fn open_with(path: &Path, baud: u32, clock: Clock) -> Result<Self, LinkError> {
        let name = path.display().to_string();
        let not_serial = |reason: &str| LinkError::NotSerial {
            device: name.clone(),
            reason: reason.to_string(),
        };
        if let Ok(meta) = std::fs::metadata(path) {
            use std::os::unix::fs::FileTypeExt;
            if !meta.file_type().is_char_device() {
                return Err(not_serial(if meta.is_dir() {
                    "a directory"
                } else {
                    "not a character device"
                }));
            }
        }
        let port = serialport::new(&name, baud)
            .timeout(Duration::from_millis(1))
            .open()
            .map_err(|e| {
                // ENOTTY: a device that is not a terminal (such as /dev/null).
                if e.description.contains("typewriter") || e.description.contains("Inappropriate ioctl") {
                    not_serial("a character device that is not a terminal")
                } else {
                    LinkError::Open {
                        device: name.clone(),
                        source: Arc::new(e),
                    }
                }
            })?;
        let (tx, out_rx) = mpsc::channel(64);
        let thread_clock = clock.clone();
        let health = Arc::new(LinkHealth::default());
        let thread_health = health.clone();
        // Unbounded toward the async side: the I/O thread never waits for it.
        let (in_tx, rx) = mpsc::unbounded_channel();
        std::thread::Builder::new()
            .name(format!("serial {name}"))
            .spawn(move || {
                crate::realtime::raise_current_thread_logged("serial link");
                io_thread(port, out_rx, in_tx, thread_clock, thread_health)
            })
            .map_err(|e| LinkError::Open {
                device: name,
                source: Arc::new(serialport::Error::new(
                    serialport::ErrorKind::Io(e.kind()),
                    e.to_string(),
                )),
            })?;
        Ok(Self {
            tx,
            rx,
            closed: None,
            clock,
            health,
        })
    }
}

impl MotionLink for SerialLink {
    async fn send(&mut self, msg: HostMessage) -> Result<(), LinkError> {
        if let Some(e) = &self.closed {
            return Err(e.clone());
        }
        // Refused here, to the caller, rather than skipped on the I/O thread.
        message::encode(&msg).map_err(|source| LinkError::Encode {
            message: format!("{msg:?}"),
            source,
        })?;
        self.tx
            .send(msg)
            .await
            .map_err(|_| LinkError::Disconnected("the serial thread has stopped".into()))
    }

    fn clock(&self) -> Clock {
        self.clock.clone()
    }

    fn health(&self) -> Option<Arc<LinkHealth>> {
        Some(self.health.clone())
    }

    async fn recv(&mut self) -> Result<(McuMessage, f64), LinkError> {
        if let Some(e) = &self.closed {
            return Err(e.clone());
        }
        match self.rx.recv().await {
            Some(Event::Message(m, at)) => Ok((m, at)),
            Some(Event::Closed(e)) => {
                self.closed = Some(e.clone());
                Err(e)
            }
            None => Err(LinkError::Disconnected("the serial thread has stopped".into())),
        }
    }
}

/// Writes bytes to the device; a failed write means the device is gone.
fn send(port: &mut Box<dyn serialport::SerialPort>, bytes: &[u8]) -> Result<(), LinkError> {
    port.write_all(bytes).map_err(|e| LinkError::Io {
        what: "write",
        source: Arc::new(e),
    })
}

/// The spacing of link-reset frames (spec section 3.1).
const RESET_EVERY: Duration = Duration::from_millis(50);

/// How long the link reset may take before the device is declared silent.
const RESET_PATIENCE: Duration = Duration::from_secs(2);

fn is_quiet(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
    )
}

fn io_thread(
    port: Box<dyn serialport::SerialPort>,
    mut out: mpsc::Receiver<HostMessage>,
    events: mpsc::UnboundedSender<Event>,
    clock: Clock,
    health: Arc<LinkHealth>,
) {
    let mut io = IoThread::new(port, health);
    let close = |e: LinkError| {
        let _ = events.send(Event::Closed(e));
    };
    // Flush a receiver that may have started mid-frame, then start a session.
    let first = match send(&mut io.port, &[0]).and_then(|()| io.reset_link()) {
        Ok(after_echo) => after_echo,
        Err(e) => return close(e),
    };
    // The MCU's first frames of the session may have come in the echo's read.
    match io.deliver(first, &events, &clock) {
        Ok(()) => {}
        Err(Stop::Quiet) => return,
        Err(Stop::Closed(e)) => return close(e),
    }
    let mut pass = PassTimer::start(&SECTIONS);
    loop {
        let last = std::mem::replace(&mut pass, PassTimer::start(&SECTIONS));
        if last.elapsed() > Duration::from_millis(40) {
            let why = last.explain();
            tracing::warn!(
                late_ms = last.elapsed().as_secs_f64() * 1e3,
                stolen_ms = why.stolen_ms,
                why = %why,
                "the serial thread ran late"
            );
        }
        match io.pass(&mut out, &events, &clock, &mut pass) {
            Ok(()) => {}
            Err(Stop::Quiet) => return,
            Err(Stop::Closed(e)) => return close(e),
        }
    }
}

/// Why the I/O thread ends.
enum Stop {
    /// The session's side is gone: nobody to tell.
    Quiet,
    /// The link failed: the session hears why.
    Closed(LinkError),
}

impl From<LinkError> for Stop {
    fn from(e: LinkError) -> Self {
        Self::Closed(e)
    }
}

/// The I/O thread's state: the reliable link's window, the frame decoder,
/// and what waits to go out.
struct IoThread {
    port: Box<dyn serialport::SerialPort>,
    start: Instant,
    link: Link<{ MAX_HOST_WINDOW }>,
    decoder: Decoder,
    frame: [u8; MAX_FRAME],
    read_buf: [u8; 512],
    last_sent: Instant,
    /// The last host frame of any kind (acks too): the wire's silence.
    last_frame: Instant,
    health: Arc<LinkHealth>,
    backlog: VecDeque<HostMessage>,
    /// What went out under which seq, to name the message of a `Refused`.
    sent_log: VecDeque<(u8, HostMessage)>,
}

impl IoThread {
    fn new(port: Box<dyn serialport::SerialPort>, health: Arc<LinkHealth>) -> Self {
        // The window is the MCU's advertised receive window once `Identify` arrives.
        let mut link: Link<{ MAX_HOST_WINDOW }> = Link::new();
        link.set_peer_window(1);
        Self {
            port,
            start: Instant::now(),
            link,
            decoder: Decoder::new(),
            frame: [0u8; MAX_FRAME],
            read_buf: [0u8; 512],
            last_sent: Instant::now(),
            last_frame: Instant::now(),
            health,
            backlog: VecDeque::new(),
            sent_log: VecDeque::new(),
        }
    }

    /// The link's clock [µs since the thread started].
    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    /// One pass of the thread's loop, its sections timed in `timer`.
    fn pass(
        &mut self,
        out: &mut mpsc::Receiver<HostMessage>,
        events: &mpsc::UnboundedSender<Event>,
        clock: &Clock,
        timer: &mut PassTimer,
    ) -> Result<(), Stop> {
        self.take_outgoing(out)?;
        timer.mark();
        self.heartbeat()?;
        timer.mark();
        self.send_backlog()?;
        timer.mark();
        self.poll()?;
        timer.mark();
        self.read(events, clock)?;
        timer.mark();
        Ok(())
    }

    /// Everything the session queued, behind what waits already.
    fn take_outgoing(&mut self, out: &mut mpsc::Receiver<HostMessage>) -> Result<(), Stop> {
        loop {
            match out.try_recv() {
                Ok(m) => self.backlog.push_back(m),
                Err(mpsc::error::TryRecvError::Empty) => return Ok(()),
                Err(mpsc::error::TryRecvError::Disconnected) => return Err(Stop::Quiet),
            }
        }
    }

    /// A heartbeat when nothing went out for a while; with the window full
    /// (acks lost), a pure ack still feeds the MCU's watchdog.
    fn heartbeat(&mut self) -> Result<(), Stop> {
        if self.last_sent.elapsed() < HEARTBEAT_EVERY {
            return Ok(());
        }
        if self.backlog.is_empty() && self.link.can_send() {
            self.backlog.push_back(HostMessage::Heartbeat);
        } else {
            let n = self.link.keepalive(&mut self.frame);
            self.put(n)?;
            self.last_sent = Instant::now();
        }
        Ok(())
    }

    /// Writes the frame in `self.frame[..n]`, timing the wire's silence before it.
    fn put(&mut self, n: usize) -> Result<(), LinkError> {
        send(&mut self.port, &self.frame[..n])?;
        let now = Instant::now();
        self.health.sent_after(now - self.last_frame);
        self.last_frame = now;
        Ok(())
    }

    /// Sends what waits while the MCU's window has room.
    fn send_backlog(&mut self) -> Result<(), Stop> {
        while self.link.can_send() {
            let Some(m) = self.backlog.pop_front() else { break };
            // `send` checked it: unreachable, but never skipped silently.
            let payload = message::encode(&m).map_err(|source| LinkError::Encode {
                message: format!("{m:?}"),
                source,
            })?;
            let seq = self.link.next_seq();
            let now = self.now_us();
            let Ok(n) = self.link.send(&payload, now, &mut self.frame) else {
                self.backlog.push_front(m);
                break;
            };
            self.put(n)?;
            self.last_sent = Instant::now();
            self.sent_log.push_back((seq, m));
            if self.sent_log.len() > 256 {
                self.sent_log.pop_front();
            }
        }
        Ok(())
    }

    /// Every retransmission and ack due, in one pass (as the firmware does):
    /// one frame per pass would space a go-back-N batch by the read timeout,
    /// 16 ms or more for a full window on a busy PC, and under heavy loss the
    /// reel's queue drained behind it. A link with no acks for too long is dead.
    fn poll(&mut self) -> Result<(), Stop> {
        let now = self.now_us();
        while let Some(n) = self.link.poll(now, &mut self.frame) {
            self.put(n)?;
        }
        self.health.set_retransmitted(self.link.stats().retransmitted);
        if self.link.dead() {
            return Err(LinkError::Disconnected(
                "no acknowledgement from the MCU (link dead after 8 retransmission timeouts)".into(),
            )
            .into());
        }
        Ok(())
    }

    /// Reads what the port has (waiting at most its timeout) and hands every
    /// message to the session, stamped on `clock` at the read.
    /// The link reset of spec section 3.1: a reset frame with a fresh nonce
    /// every 50 ms until the MCU answers one with that nonce echoed. Frames of
    /// an earlier session that are still on the wire are ignored meanwhile.
    /// Returns where in `read_buf` the bytes after the echo are: the session
    /// starts there in the byte stream.
    fn reset_link(&mut self) -> Result<Range<usize>, LinkError> {
        let start = Instant::now();
        let mut nonce = 0u8;
        let mut sent = start - RESET_EVERY;
        while start.elapsed() < RESET_PATIENCE {
            if sent.elapsed() >= RESET_EVERY {
                nonce = nonce % 255 + 1;
                let n = encode_reset(nonce, 0, &mut self.frame);
                send(&mut self.port, &self.frame[..n])?;
                sent = Instant::now();
            }
            let n = match self.port.read(&mut self.read_buf) {
                Ok(0) => return Err(LinkError::Disconnected("the device closed (read returned 0)".into())),
                Ok(n) => n,
                Err(e) if is_quiet(&e) => continue,
                Err(e) => {
                    return Err(LinkError::Io {
                        what: "read",
                        source: Arc::new(e),
                    })
                }
            };
            for k in 0..n {
                if let Some(Ok(f)) = self.decoder.push(self.read_buf[k]) {
                    if f.reset && f.ack == nonce {
                        return Ok(k + 1..n);
                    }
                }
            }
        }
        Err(LinkError::Timeout("the MCU's answer to a link reset"))
    }

    fn read(&mut self, events: &mpsc::UnboundedSender<Event>, clock: &Clock) -> Result<(), Stop> {
        let n = match self.port.read(&mut self.read_buf) {
            Ok(0) => return Err(LinkError::Disconnected("the device closed (read returned 0)".into()).into()),
            Ok(n) => n,
            Err(e) if is_quiet(&e) => return Ok(()),
            Err(e) => {
                return Err(LinkError::Io {
                    what: "read",
                    source: Arc::new(e),
                }
                .into())
            }
        };
        self.deliver(0..n, events, clock)
    }

    /// Decodes `read_buf[bytes]` and hands the session what the link delivers.
    fn deliver(
        &mut self,
        bytes: Range<usize>,
        events: &mpsc::UnboundedSender<Event>,
        clock: &Clock,
    ) -> Result<(), Stop> {
        let at = clock.now_s();
        for k in bytes {
            let Some(Ok(f)) = self.decoder.push(self.read_buf[k]) else {
                continue;
            };
            let now = self.now_us();
            let payload: &[u8] = match self.link.receive(&f, now) {
                Received::Data(p) => p,
                // An answer to an earlier reset of ours is stale; nonce 0 means the MCU lost the session.
                Received::Reset(_, 0) => return Err(LinkError::Reset.into()),
                _ => continue,
            };
            let msg = message::decode::<McuMessage>(payload).map_err(LinkError::Malformed)?;
            match msg {
                McuMessage::Identify { receive_window, .. } => self.link.set_peer_window(receive_window),
                McuMessage::Refused { seq, reason, .. } => {
                    let what = self.sent_log.iter().rev().find(|s| s.0 == seq).map(|s| s.1);
                    tracing::warn!(seq, ?what, ?reason, "the MCU refused a message");
                }
                _ => {}
            }
            events.send(Event::Message(msg, at)).map_err(|_| Stop::Quiet)?;
        }
        Ok(())
    }
}

#[cfg(test)]
#[path = "serial_tests.rs"]
mod tests;
