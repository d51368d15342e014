//! The whole simulated rig in-process, for daemon tests: the firmware core,
//! the physics and the synthetic camera behind the daemon's own endpoints (a
//! [`MotionLink`] and a [`FrameSource`]), on a [`ManualClock`] that is the
//! MCU's clock. The daemon runs unchanged (`tetherlab::daemon::execute`) with
//! no pty, no process and no socket.
//!
//! Time moves like this: whenever the daemon waits for the MCU (`recv`) and
//! nothing is there, the MCU runs to its next event (at most 1 ms on) and
//! the clock follows, so a run goes as fast as the host can act. While the
//! daemon waits for something else (the camera's first frame, the logger
//! draining after the run), a driver thread plays the serial I/O thread:
//! heartbeats every 20 ms of MCU time and the clock moving 1 ms per ms.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tetherlab::clock::Stopwatch;

use firmware_core::{Firmware, FirmwareConfig};
use firmware_protocol::frame::{encode_reset, Decoder};
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, Axis, HostMessage, McuMessage};
use firmware_protocol::MAX_FRAME;
use tetherlab::clock::{Clock, ManualClock};
use tetherlab::dynamics::Model;
use tetherlab::link::{LinkError, MotionLink};
use tetherlab::vision::source::{Frame, FrameClock, FrameSource, SourceError};

use crate::board::SimBoard;
use crate::camera::Camera;
use crate::physics::Physics;
use crate::runtime::{Record, TruthSource};

/// The MCU, its pins, the physics and the host end of the link.
#[derive(Debug)]
struct Core {
    fw: Firmware,
    board: SimBoard,
    now: u64,
    hz: f64,
    physics: Physics,
    host: Link<64>,
    decoder: Decoder,
    inbox: VecDeque<McuMessage>,
    last_host_frame: u64,
}

/// The in-process rig: hand out its link and camera to a run.
#[derive(Debug, Clone)]
pub struct InProcessRig {
    core: Arc<Mutex<Core>>,
    record: Arc<Mutex<Record>>,
    clock: Arc<ManualClock>,
    /// Wall time [ns since `start`] the daemon last waited on the link.
    polled_ns: Arc<AtomicU64>,
    start: Stopwatch,
    stop: Arc<AtomicBool>,
}

impl InProcessRig {
    /// A booted MCU at clock 0 with the physics of `model` (climber at
    /// `l1_start_m` at reel position 0), its driver thread running.
    pub fn start(cfg: FirmwareConfig, model: Model, l1_start_m: f64) -> Self {
        let mut core = Core {
            fw: Firmware::boot(cfg, 0),
            board: SimBoard::default(),
            now: 0,
            hz: f64::from(cfg.clock_hz),
            physics: Physics::new(model, l1_start_m, f64::from(cfg.axes[Axis::Reel].steps_per_unit)),
            host: Link::new(),
            decoder: Decoder::new(),
            inbox: VecDeque::new(),
            last_host_frame: 0,
        };
        core.host.set_peer_window(cfg.receive_window);
        // The link reset of spec section 3.1, answered at once.
        let mut frame = [0u8; MAX_FRAME];
        let n = encode_reset(1, 0, &mut frame);
        core.fw.receive(&frame[..n], 0, &mut core.board);
        crate::board::advance_due(&mut core.fw, 0, &mut core.board);
        core.board.out.clear();
        let rig = Self {
            core: Arc::new(Mutex::new(core)),
            record: Arc::new(Mutex::new(Record::default())),
            clock: ManualClock::new(),
            polled_ns: Arc::new(AtomicU64::new(0)),
            start: Stopwatch::start(),
            stop: Arc::new(AtomicBool::new(false)),
        };
        let driver = rig.clone();
        std::thread::spawn(move || driver.drive());
        rig
    }

    /// The link the daemon opens.
    pub fn link(&self) -> InProcessLink {
        InProcessLink(self.clone())
    }

    /// The true state, for the camera and the test.
    pub fn truth(&self) -> TruthSource {
        TruthSource::new(self.record.clone())
    }

    /// What the MCU did so far.
    pub fn record(&self) -> Record {
        self.record.lock().map(|r| r.clone()).unwrap_or_default()
    }

    /// Stops the driver thread.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
    }

    fn wall_ns(&self) -> u64 {
        self.start.elapsed().as_nanos() as u64
    }

    /// The serial I/O thread's part, and time while the daemon waits elsewhere.
    fn drive(&self) {
        while !self.stop.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(1));
            let idle = self.wall_ns().saturating_sub(self.polled_ns.load(Ordering::SeqCst)) > 5_000_000;
            let Ok(mut c) = self.core.lock() else { return };
            if idle {
                let to = c.now + (1e-3 * c.hz) as u64;
                self.step_to(&mut c, to);
            }
        }
    }

    /// Runs the MCU to `to` event by event, with heartbeats and acks from the host end.
    fn step_to(&self, c: &mut Core, to: u64) {
        while c.now < to {
            let next = c.fw.next_wake().map_or(to, |t| t.clamp(c.now + 1, to));
            c.now = next;
            let now = c.now;
            let Core { fw, board, .. } = c;
            fw.advance(now, board);
            self.after_mcu(c);
            if c.now - c.last_host_frame > (0.02 * c.hz) as u64 {
                let _ = send(c, &HostMessage::Heartbeat);
            }
        }
        self.clock.set_s(c.now as f64 / c.hz);
    }

    /// Takes what the MCU sent and did: messages to the inbox, steps to the physics.
    fn after_mcu(&self, c: &mut Core) {
        let out = std::mem::take(&mut c.board.out);
        let now_us = (c.now as f64 / c.hz * 1e6) as u64;
        for b in out {
            let Some(Ok(f)) = c.decoder.push(b) else { continue };
            if let Received::Data(p) = c.host.receive(&f, now_us) {
                if let Ok(m) = message::decode::<McuMessage>(p) {
                    c.inbox.push_back(m);
                }
            }
        }
        let (steps, release) = c.board.take_motion();
        let truth = c.physics.feed(&steps[0], release, c.now, c.hz);
        if let Ok(mut r) = self.record.lock() {
            r.add(truth, &steps, release);
            r.now = c.now;
            r.shutdowns.clone_from(&c.board.shutdowns);
        }
    }
}

/// Frames a host message onto the MCU at its clock now.
fn send(c: &mut Core, m: &HostMessage) -> Result<(), LinkError> {
    let payload = message::encode(m).map_err(|source| LinkError::Encode {
        message: format!("{m:?}"),
        source,
    })?;
    let mut frame = [0u8; MAX_FRAME];
    let now_us = (c.now as f64 / c.hz * 1e6) as u64;
    let n = c
        .host
        .send(&payload, now_us, &mut frame)
        .map_err(|e| LinkError::Protocol(format!("the in-process link refused {m:?}: {e:?}")))?;
    let now = c.now;
    let Core { fw, board, .. } = c;
    fw.receive(&frame[..n], now, board);
    crate::board::advance_due(fw, now, board);
    c.last_host_frame = now;
    Ok(())
}

/// The daemon's end of the in-process rig.
#[derive(Debug)]
pub struct InProcessLink(InProcessRig);

impl MotionLink for InProcessLink {
    async fn send(&mut self, msg: HostMessage) -> Result<(), LinkError> {
        let rig = &self.0;
        let mut c = rig
            .core
            .lock()
            .map_err(|_| LinkError::Disconnected("the in-process MCU panicked".into()))?;
        send(&mut c, &msg)?;
        rig.after_mcu(&mut c);
        Ok(())
    }

    async fn recv(&mut self) -> Result<(McuMessage, f64), LinkError> {
        loop {
            {
                let rig = &self.0;
                rig.polled_ns.store(rig.wall_ns(), Ordering::SeqCst);
                let mut c = rig
                    .core
                    .lock()
                    .map_err(|_| LinkError::Disconnected("the in-process MCU panicked".into()))?;
                if let Some(m) = c.inbox.pop_front() {
                    return Ok((m, c.now as f64 / c.hz));
                }
                // Nothing there: the MCU runs on, at most 1 ms.
                let to = c.now + (1e-3 * c.hz) as u64;
                rig.step_to(&mut c, to);
            }
            tokio::task::yield_now().await;
        }
    }

    fn clock(&self) -> Clock {
        self.0.clock.clone()
    }
}

/// The synthetic camera in-process: frames of the true state from MCU time 0
/// at `fps`, stamped on the MCU clock, JPEG kept for the recording.
#[derive(Debug)]
pub struct InProcessCamera {
    /// The renderer.
    pub camera: Camera,
    /// The rig model (marker positions).
    pub model: Model,
    /// The true state.
    pub truth: TruthSource,
    /// The main shaft's scale and the MCU clock [Hz]: where a fixed camera sees the table.
    pub shaft: (tetherlab::link::scale::AxisScale, f64),
    /// Frames per second on the MCU clock.
    pub fps: f64,
    /// Frame number next.
    pub next: u64,
}

impl FrameSource for InProcessCamera {
    fn next_frame(&mut self) -> Result<Option<Frame>, SourceError> {
        let t_s = self.next as f64 / self.fps;
        let waited = Stopwatch::start();
        let state = loop {
            if let Some(s) = self.truth.at(t_s) {
                break s;
            }
            if waited.elapsed() > Duration::from_secs(10) {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(200));
        };
        let shaft_rad = self.truth.shaft_rad_at(t_s, &self.shaft.0, self.shaft.1);
        let m = crate::stream::markers(&self.model, &state, t_s, shaft_rad);
        let fail = |e: opencv::Error| SourceError::Device {
            device: "in-process camera".into(),
            reason: e.to_string(),
        };
        let jpeg = crate::stream::render_jpeg(&self.camera, &m, self.next, 90).map_err(fail)?;
        let (w, h) = self.camera.size_px();
        self.next += 1;
        Ok(Some(Frame {
            pixels: tetherlab::vision::pixels::Pixels::jpeg(jpeg, w, h),
            index: self.next - 1,
            t_s,
            truth: Some(self.camera.truth(&m)),
        }))
    }

    fn len_hint(&self) -> Option<u64> {
        None
    }

    fn clock(&self) -> FrameClock {
        FrameClock::Mcu
    }
}

impl Drop for InProcessLink {
    fn drop(&mut self) {
        // The daemon closed the link: its heartbeats stop with it.
        self.0.stop();
    }
}
