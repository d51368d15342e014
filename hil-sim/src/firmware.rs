//! The firmware side of the protocol, driven by explicit time: feed it the
//! bytes that arrive and the MCU clock, collect the bytes it sends.

use std::collections::VecDeque;

use firmware_protocol::frame::Decoder;
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, AxisCaps, FaultFlags, HostMessage, McuMessage, ShutdownReason, AXES};
use firmware_protocol::{MAX_FRAME, PROTOCOL_VERSION};

use crate::axis::Axis;

/// Frames the emulated MCU buffers from the host (its advertised window).
pub const RECEIVE_WINDOW: u8 = 16;

/// The fault generator of the simulator: xorshift64, uniform in [0, 1).
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    /// The next uniform number in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// What the emulated MCU is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirmwareConfig {
    /// MCU clock [Hz].
    pub clock_hz: u32,
    /// Host silence that stops all motion [ms].
    pub heartbeat_timeout_ms: u16,
    /// Firmware build number reported in the handshake.
    pub firmware_version: u16,
    /// Axes: reel, main shaft, slider.
    pub axes: [AxisCaps; AXES],
}

impl FirmwareConfig {
    /// The paper's rig as emulated by default: a 1 MHz MCU clock; the reel at
    /// 40000 steps/m over +-0.5 m; the main shaft at 32000 steps/rev; no slider.
    pub fn paper_rig() -> Self {
        let reel = AxisCaps {
            present: true,
            steps_per_unit: 40_000.0,
            max_step_rate_hz: 20_000,
            queue_capacity: 128,
            min_position: -20_000,
            max_position: 20_000,
        };
        let shaft = AxisCaps {
            steps_per_unit: 32_000.0,
            min_position: i32::MIN,
            max_position: i32::MAX,
            ..reel
        };
        let slider = AxisCaps {
            present: false,
            steps_per_unit: 1.0,
            max_step_rate_hz: 1,
            queue_capacity: 1,
            min_position: 0,
            max_position: 0,
        };
        Self {
            clock_hz: 1_000_000,
            heartbeat_timeout_ms: 250,
            firmware_version: 1,
            axes: [reel, shaft, slider],
        }
    }
}

/// The emulated MCU.
#[derive(Debug)]
pub struct Firmware {
    cfg: FirmwareConfig,
    link: Link<4>,
    decoder: Decoder,
    axes: [Axis; AXES],
    shutdown: Option<ShutdownReason>,
    last_host_frame: u64,
    drivers_on: bool,
    clamp_hold: bool,
    telemetry_period: u64,
    next_telemetry: u64,
    pending: VecDeque<McuMessage>,
    out: Vec<u8>,
    /// Shutdowns so far, with their MCU clock.
    pub shutdowns: Vec<(ShutdownReason, u64)>,
    /// Probability that a reel step is lost (fault injection).
    pub stall_rate: f64,
    /// Watchdog timeout in ticks, if not the configured milliseconds (fast mode
    /// keeps the watchdog in wall time while the MCU clock runs faster).
    pub watchdog_ticks: Option<u64>,
    stall_rng: Rng,
}

impl Firmware {
    /// A freshly booted MCU at clock `now`: shut down with reason `Reset` until the host clears it.
    pub fn boot(cfg: FirmwareConfig, now: u64) -> Self {
        let mut fw = Self {
            cfg,
            // Retransmit within the host's patience: backoff capped at 200 ms.
            link: Link::with_rto(firmware_protocol::RtoEstimator::new(100_000, 25_000, 200_000)),
            decoder: Decoder::new(),
            axes: cfg.axes.map(|c| Axis::new(c, cfg.clock_hz)),
            shutdown: None,
            last_host_frame: now,
            drivers_on: false,
            clamp_hold: true,
            telemetry_period: 0,
            next_telemetry: 0,
            pending: VecDeque::new(),
            out: Vec::new(),
            shutdowns: Vec::new(),
            stall_rate: 0.0,
            watchdog_ticks: None,
            stall_rng: Rng(0x9E37_79B9_7F4A_7C15),
        };
        fw.shut_down(ShutdownReason::Reset, now);
        fw
    }

    /// Why the MCU is shut down, if it is.
    pub fn shutdown_reason(&self) -> Option<ShutdownReason> {
        self.shutdown
    }

    /// The clamp holds the subsatellite.
    pub fn clamp_hold(&self) -> bool {
        self.clamp_hold
    }

    /// MCU clock of the last intact host frame.
    pub fn last_host_frame(&self) -> u64 {
        self.last_host_frame
    }

    /// An axis, for inspection (position, step log).
    pub fn axis(&self, i: usize) -> &Axis {
        &self.axes[i]
    }

    /// An axis, to switch on its step log.
    pub fn axis_mut(&mut self, i: usize) -> &mut Axis {
        &mut self.axes[i]
    }

    /// Bytes received from the host at MCU clock `now`.
    pub fn receive(&mut self, bytes: &[u8], now: u64) {
        self.advance(now);
        for &b in bytes {
            let Some(Ok(frame)) = self.decoder.push(b) else {
                continue;
            };
            self.last_host_frame = now;
            let payload = match self.link.receive(&frame, self.us(now)) {
                Received::Data(p) => p.to_vec(),
                _ => continue,
            };
            match message::decode::<HostMessage>(&payload) {
                Ok(msg) => self.handle(msg, now),
                Err(_) => self.reply(McuMessage::Refused {
                    reason: ShutdownReason::ShutDown,
                }),
            }
        }
        self.flush(now);
    }

    /// Runs the MCU up to clock `now`: steps, watchdog, telemetry, retransmissions.
    pub fn advance(&mut self, now: u64) {
        if self.shutdown.is_none() {
            let timeout = self
                .watchdog_ticks
                .unwrap_or(u64::from(self.cfg.heartbeat_timeout_ms) * u64::from(self.cfg.clock_hz) / 1000);
            // Steps due before the watchdog fired still happen; none after.
            let horizon = now.min(self.last_host_frame + timeout);
            let (rate, rng) = (self.stall_rate, &mut self.stall_rng);
            let mut stall = || rate > 0.0 && rng.uniform() < rate;
            let mut failed = None;
            for (i, axis) in self.axes.iter_mut().enumerate() {
                let result = if i == 0 {
                    axis.advance(horizon, &mut stall)
                } else {
                    axis.advance(horizon, &mut || false)
                };
                if let Err(reason) = result {
                    failed = Some(reason);
                    break;
                }
            }
            if let Some(reason) = failed {
                self.shut_down(reason, horizon);
            }
            if self.shutdown.is_none() && now > self.last_host_frame + timeout {
                self.shut_down(ShutdownReason::HeartbeatTimeout, self.last_host_frame + timeout);
            }
        }
        if self.telemetry_period > 0 && now >= self.next_telemetry {
            self.next_telemetry = now + self.telemetry_period;
            let msg = self.telemetry(now);
            // Coalesced: a newer sample replaces one the link has not sent yet,
            // so a slow or lossy link never builds a backlog of stale telemetry
            // in front of clock replies and shutdown reports.
            match self
                .pending
                .iter_mut()
                .find(|m| matches!(m, McuMessage::Telemetry { .. }))
            {
                Some(old) => *old = msg,
                None => self.reply(msg),
            }
        }
        self.flush(now);
    }

    /// Takes the bytes the MCU has sent since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    fn handle(&mut self, msg: HostMessage, now: u64) {
        match msg {
            HostMessage::Identify { protocol_version } => {
                if protocol_version != PROTOCOL_VERSION {
                    self.reply(McuMessage::Refused {
                        reason: ShutdownReason::VersionMismatch,
                    });
                    return;
                }
                self.reply(McuMessage::Identify {
                    protocol_version: PROTOCOL_VERSION,
                    firmware_version: self.cfg.firmware_version,
                    clock_hz: self.cfg.clock_hz,
                    receive_window: RECEIVE_WINDOW,
                    heartbeat_timeout_ms: self.cfg.heartbeat_timeout_ms,
                    axes: self.cfg.axes,
                });
            }
            HostMessage::GetClock => self.reply(McuMessage::Clock { clock: now }),
            HostMessage::Heartbeat => {}
            HostMessage::ConfigureTelemetry { period_ticks } => {
                self.telemetry_period = u64::from(period_ticks);
                self.next_telemetry = now;
            }
            HostMessage::EmergencyStop => self.shut_down(ShutdownReason::EmergencyStop, now),
            HostMessage::ClearShutdown => {
                self.shutdown = None;
                self.drivers_on = false;
            }
            _ if self.shutdown.is_some() => self.reply(McuMessage::Refused {
                reason: ShutdownReason::ShutDown,
            }),
            HostMessage::ResetStepClock { axis, clock } => self.axes[axis as usize].reset_step_clock(clock),
            HostMessage::QueueStep {
                axis,
                dir,
                interval,
                count,
                add,
                more,
            } => {
                if let Err(reason) = self.axes[axis as usize].queue(dir, interval, count, add, more, now) {
                    self.shut_down(reason, now);
                }
            }
            HostMessage::EnableDrivers { on } => self.drivers_on = on,
            HostMessage::Halt { axis } => self.axes[axis as usize].stop(),
            HostMessage::Clamp { hold } => self.clamp_hold = hold,
        }
    }

    fn telemetry(&self, now: u64) -> McuMessage {
        let mut faults = 0;
        if self.shutdown.is_some() {
            faults |= FaultFlags::SHUTDOWN;
        }
        if self.drivers_on {
            faults |= FaultFlags::DRIVERS_ON;
        }
        McuMessage::Telemetry {
            clock: now,
            position: std::array::from_fn(|i| self.axes[i].position()),
            queue_depth: std::array::from_fn(|i| self.axes[i].queue_depth()),
            faults,
            limit_switches: 0,
            clamp_hold: self.clamp_hold,
        }
    }

    fn shut_down(&mut self, reason: ShutdownReason, clock: u64) {
        for a in &mut self.axes {
            a.stop();
        }
        self.drivers_on = false;
        self.shutdown = Some(reason);
        self.shutdowns.push((reason, clock));
        self.reply(McuMessage::Shutdown { reason, clock });
    }

    fn reply(&mut self, msg: McuMessage) {
        self.pending.push_back(msg);
    }

    fn flush(&mut self, now: u64) {
        let now_us = self.us(now);
        let mut buf = [0u8; MAX_FRAME];
        while self.link.can_send() {
            let Some(msg) = self.pending.pop_front() else { break };
            let Ok(payload) = message::encode(&msg) else { continue };
            if let Ok(n) = self.link.send(&payload, now_us, &mut buf) {
                self.out.extend_from_slice(&buf[..n]);
            }
        }
        // A dead link (host gone) only stops retransmitting; the watchdog handles safety.
        while let Ok(Some(n)) = self.link.poll(now_us, &mut buf) {
            self.out.extend_from_slice(&buf[..n]);
        }
    }

    fn us(&self, ticks: u64) -> u64 {
        (u128::from(ticks) * 1_000_000 / u128::from(self.cfg.clock_hz)) as u64
    }
}
