//! The simulated rig around an external MCU, the firmware in QEMU
//! (`firmware/boards/qemu`): instead of running the core itself, it reads the
//! MCU's pin events from their serial stream (`firmware/boards/qemu/src/events.rs`:
//! COBS frames of `kind, arg, clock: u64 LE`) and drives the same physics and
//! camera with them. The MCU clock is the latest event's.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use firmware_protocol::message::{self, ShutdownReason};

use crate::physics::Physics;
use crate::runtime::{Record, TruthSource};

/// One pin event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PinEvent {
    /// A step of `axis` (0 reel, 1 shaft, 2 slider).
    Step {
        /// Axis index.
        axis: usize,
        /// Position increases.
        forward: bool,
        /// MCU clock [ticks].
        clock: u64,
    },
    /// The clamp servo moved (`hold` false: released).
    Clamp {
        /// Holds.
        hold: bool,
        /// MCU clock [ticks].
        clock: u64,
    },
    /// The MCU shut down.
    Shutdown {
        /// Why.
        reason: ShutdownReason,
        /// MCU clock [ticks].
        clock: u64,
    },
    /// A CPU-load report of the board (`what`: 0 busy ticks, 1 steps, 2 longest advance).
    Load {
        /// Which figure.
        what: u8,
        /// Its value.
        value: u64,
    },
    /// Anything else: only its clock matters here.
    Clock {
        /// MCU clock [ticks].
        clock: u64,
    },
}

impl PinEvent {
    /// Parses one decoded 10-byte event; `None` if it is not one.
    pub fn parse(raw: &[u8]) -> Option<Self> {
        let [kind, arg, rest @ ..] = raw else { return None };
        let clock = u64::from_le_bytes(rest.try_into().ok()?);
        Some(match kind {
            1 => PinEvent::Step {
                axis: usize::from(arg & 0x7F).min(2),
                forward: arg & 0x80 != 0,
                clock,
            },
            3 => PinEvent::Clamp { hold: *arg == 1, clock },
            4 => PinEvent::Shutdown {
                reason: message::decode(&[*arg]).ok()?,
                clock,
            },
            2 | 5 => PinEvent::Clock { clock },
            6 => PinEvent::Load {
                what: *arg,
                value: clock,
            },
            _ => return None,
        })
    }
}

/// Reassembles pin events from the byte stream; resynchronises at each `0x00`.
#[derive(Debug, Default)]
pub struct EventStream {
    frame: Vec<u8>,
}

impl EventStream {
    /// The events completed by `bytes`.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<PinEvent> {
        let mut events = Vec::new();
        for &b in bytes {
            if b != 0 {
                self.frame.push(b);
                continue;
            }
            let mut raw = std::mem::take(&mut self.frame);
            if let Ok(len) = cobs::decode_in_place(&mut raw) {
                events.extend(PinEvent::parse(&raw[..len]));
            }
        }
        events
    }
}

/// The physics and record fed by an external MCU's events.
#[derive(Debug)]
pub struct External {
    record: Arc<Mutex<Record>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl External {
    /// Opens the event stream at `events` (a pty of QEMU) and starts reading it.
    pub fn start(events: &Path, clock_hz: u32, physics: Option<Physics>) -> Result<Self, serialport::Error> {
        let port = serialport::new(events.display().to_string(), 1_000_000)
            .timeout(Duration::from_millis(5))
            .open()?;
        let record = Arc::new(Mutex::new(Record::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (r, s) = (record.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name("mcu events".into())
            .spawn(move || run(port, f64::from(clock_hz), physics, &r, &s))
            .map_err(|e| serialport::Error::new(serialport::ErrorKind::Io(e.kind()), e.to_string()))?;
        Ok(Self {
            record,
            stop,
            thread: Some(thread),
        })
    }

    /// A copy of what has been recorded so far.
    pub fn record(&self) -> Record {
        self.record.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// What the event stream showed of the link (its shutdowns), without copying the steps and truth.
    pub fn link_report(&self, clock_hz: f64) -> crate::runtime::LinkReport {
        crate::runtime::link_report_of(&self.record, clock_hz)
    }

    /// The physics' truth for the camera.
    pub fn truth(&self) -> TruthSource {
        TruthSource::new(self.record.clone())
    }
}

impl Drop for External {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(
    mut port: Box<dyn serialport::SerialPort>,
    hz: f64,
    mut physics: Option<Physics>,
    record: &Mutex<Record>,
    stop: &AtomicBool,
) {
    let mut buf = [0u8; 4096];
    let mut stream = EventStream::default();
    let mut position = [0i32; 3];
    // The event stream is the MCU's own output: a reader that falls behind
    // would back it up into the firmware (its UART1 blocks). So this thread
    // runs at real-time priority and never waits for a reader of the record.
    if let tetherlab::realtime::Priority::Normal(why) = tetherlab::realtime::raise_current_thread() {
        eprintln!("tetherlab-sim: the MCU event reader runs at normal priority (SCHED_FIFO not allowed: {why})");
    }
    let mut pending = Record::default();
    while !stop.load(Ordering::SeqCst) {
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
            Err(_) => break,
        };
        let events = stream.push(&buf[..n]);
        let mut steps: [Vec<(u64, i32)>; 3] = Default::default();
        let (mut now, mut release, mut shutdowns) = (None, None, Vec::new());
        for e in events {
            let clock = match e {
                PinEvent::Step { axis, forward, clock } => {
                    position[axis] += if forward { 1 } else { -1 };
                    steps[axis].push((clock, position[axis]));
                    clock
                }
                PinEvent::Clamp { hold, clock } => {
                    if !hold && release.is_none() {
                        release = Some(clock);
                    }
                    clock
                }
                PinEvent::Shutdown { reason, clock } => {
                    shutdowns.push((reason, clock));
                    clock
                }
                PinEvent::Clock { clock } => clock,
                PinEvent::Load { .. } => continue,
            };
            now = Some(now.map_or(clock, |n: u64| n.max(clock)));
        }
        let Some(now) = now else { continue };
        let new_truth = physics
            .as_mut()
            .map(|ph| ph.feed(&steps[0], release, now, hz))
            .unwrap_or_default();
        pending.add(new_truth, &steps, release);
        pending.shutdowns.extend(shutdowns);
        pending.now = pending.now.max(now);
        if let Ok(mut r) = record.try_lock() {
            r.merge(&mut pending);
            r.now = r.now.max(pending.now);
            r.shutdowns.append(&mut pending.shutdowns);
        }
    }
}
