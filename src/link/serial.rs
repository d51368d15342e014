//! The rig's serial device: the protocol's framing and link layer on a
//! dedicated I/O thread (the serialport crate is blocking), with tokio
//! channels to the async side. The thread sends heartbeats by itself and
//! treats `Ok(0)`, BrokenPipe, EIO and a dead link (no acks) as a disconnect.

use std::io::ErrorKind;
use std::path::Path;
use std::time::{Duration, Instant};

use firmware_protocol::frame::Decoder;
use firmware_protocol::link::{Link, LinkError as ProtoLinkError, Received};
use firmware_protocol::message::{self, HostMessage, McuMessage, ShutdownReason};
use firmware_protocol::MAX_FRAME;
use tokio::sync::mpsc;

use super::{LinkError, MotionLink};

/// Host silence after which the I/O thread sends a `Heartbeat`.
const HEARTBEAT_EVERY: Duration = Duration::from_millis(50);

/// What the I/O thread reports.
#[derive(Debug)]
enum Event {
    Message(McuMessage, Instant),
    Closed(LinkError),
}

/// A real serial device speaking the protocol.
#[derive(Debug)]
pub struct SerialLink {
    tx: mpsc::Sender<HostMessage>,
    rx: mpsc::Receiver<Event>,
    closed: Option<LinkError>,
}

impl SerialLink {
    /// Opens `path` (exclusively) and starts the I/O thread.
    pub fn open(path: &Path) -> Result<Self, LinkError> {
        let name = path.display().to_string();
        let port = serialport::new(&name, 250_000)
            .timeout(Duration::from_millis(1))
            .open()
            .map_err(|e| LinkError::Open {
                device: name.clone(),
                reason: e.to_string(),
            })?;
        let (tx, out_rx) = mpsc::channel(64);
        let (in_tx, rx) = mpsc::channel(1024);
        std::thread::Builder::new()
            .name(format!("serial {name}"))
            .spawn(move || io_thread(port, out_rx, in_tx))
            .map_err(|e| LinkError::Open {
                device: name,
                reason: e.to_string(),
            })?;
        Ok(Self { tx, rx, closed: None })
    }
}

impl MotionLink for SerialLink {
    async fn send(&mut self, msg: HostMessage) -> Result<(), LinkError> {
        if let Some(e) = &self.closed {
            return Err(e.clone());
        }
        self.tx
            .send(msg)
            .await
            .map_err(|_| LinkError::Disconnected("the serial thread has stopped".into()))
    }

    async fn recv(&mut self) -> Result<(McuMessage, Instant), LinkError> {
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
    port.write_all(bytes)
        .map_err(|e| LinkError::Disconnected(format!("write failed: {e}")))
}

fn io_thread(
    mut port: Box<dyn serialport::SerialPort>,
    mut out: mpsc::Receiver<HostMessage>,
    events: mpsc::Sender<Event>,
) {
    let start = Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    // Retransmissions must beat the MCU's 250 ms watchdog: cap the backoff at 200 ms.
    let mut link: Link<16> = Link::with_rto(firmware_protocol::RtoEstimator::new(100_000, 25_000, 200_000));
    let mut decoder = Decoder::new();
    let mut frame = [0u8; MAX_FRAME];
    let mut read_buf = [0u8; 512];
    let mut last_sent = Instant::now();
    let mut backlog: std::collections::VecDeque<HostMessage> = std::collections::VecDeque::new();
    let close = |e: LinkError| {
        let _ = events.blocking_send(Event::Closed(e));
    };
    // Flush a receiver that may have started mid-frame.
    if let Err(e) = send(&mut port, &[0]) {
        return close(e);
    }
    loop {
        loop {
            match out.try_recv() {
                Ok(m) => backlog.push_back(m),
                Err(mpsc::error::TryRecvError::Empty) => break,
                Err(mpsc::error::TryRecvError::Disconnected) => return,
            }
        }
        if last_sent.elapsed() >= HEARTBEAT_EVERY {
            if backlog.is_empty() && link.can_send() {
                backlog.push_back(HostMessage::Heartbeat);
            } else {
                // Window full (acks lost): a pure ack still feeds the MCU's watchdog.
                let n = link.keepalive(&mut frame);
                if let Err(e) = send(&mut port, &frame[..n]) {
                    return close(e);
                }
                last_sent = Instant::now();
            }
        }
        while link.can_send() {
            let Some(m) = backlog.pop_front() else { break };
            let Ok(payload) = message::encode(&m) else { continue };
            match link.send(&payload, now_us(), &mut frame) {
                Ok(n) => {
                    if let Err(e) = send(&mut port, &frame[..n]) {
                        return close(e);
                    }
                    last_sent = Instant::now();
                }
                Err(_) => {
                    backlog.push_front(m);
                    break;
                }
            }
        }
        match link.poll(now_us(), &mut frame) {
            Ok(Some(n)) => {
                if let Err(e) = send(&mut port, &frame[..n]) {
                    return close(e);
                }
            }
            Ok(None) => {}
            Err(ProtoLinkError::Timeout) => {
                return close(LinkError::Disconnected(
                    "no acknowledgement from the MCU (link timeout)".into(),
                ))
            }
            Err(ProtoLinkError::WindowFull) => {}
        }
        match port.read(&mut read_buf) {
            Ok(0) => return close(LinkError::Disconnected("the device closed (read returned 0)".into())),
            Ok(n) => {
                let at = Instant::now();
                for &b in &read_buf[..n] {
                    let Some(Ok(f)) = decoder.push(b) else { continue };
                    let received = link.receive(&f, now_us());
                    let payload: &[u8] = match received {
                        Received::Data(p) => p,
                        // The MCU's sequence numbers restart at boot: recognise its reset report anyway.
                        Received::Duplicate | Received::OutOfOrder => match message::decode::<McuMessage>(&f.payload) {
                            Ok(McuMessage::Shutdown {
                                reason: ShutdownReason::Reset,
                                clock,
                            }) => {
                                let _ = events.blocking_send(Event::Message(
                                    McuMessage::Shutdown {
                                        reason: ShutdownReason::Reset,
                                        clock,
                                    },
                                    at,
                                ));
                                continue;
                            }
                            _ => continue,
                        },
                        Received::AckOnly => continue,
                    };
                    match message::decode::<McuMessage>(payload) {
                        Ok(m) => {
                            if events.blocking_send(Event::Message(m, at)).is_err() {
                                return;
                            }
                        }
                        Err(_) => return close(LinkError::Protocol("malformed message from the MCU".into())),
                    }
                }
            }
            Err(e)
                if e.kind() == ErrorKind::TimedOut
                    || e.kind() == ErrorKind::WouldBlock
                    || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return close(LinkError::Disconnected(format!("read failed: {e}"))),
        }
    }
}
