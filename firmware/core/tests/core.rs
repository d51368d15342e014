//! The firmware core on the host with a manual clock and a recording board:
//! step-exact execution, the fail-safes, timed actions, the telemetry grid,
//! link resets. Deterministic: time passes only by argument.

use firmware_core::hal::{ClampServo, Indicator, Inputs, Outputs, Steppers, Transmit};
use firmware_core::{Firmware, FirmwareConfig};
use firmware_protocol::frame::{encode_reset, Decoder};
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{
    self, Action, Axis, Direction, HostMessage, McuMessage, RefuseReason, ShutdownReason,
};
use firmware_protocol::MAX_FRAME;

#[derive(Default)]
struct Board {
    out: Vec<u8>,
    steps: Vec<(Axis, bool, u64)>,
    pins: Vec<(&'static str, bool, u64)>,
    estop: bool,
    limits: u8,
    shutdowns: Vec<(ShutdownReason, u64)>,
}

impl Steppers for Board {
    fn step(&mut self, axis: Axis, forward: bool, due: u64) {
        self.steps.push((axis, forward, due));
    }
    fn set_drivers(&mut self, on: bool, due: u64) -> u64 {
        self.pins.push(("drivers", on, due));
        due
    }
}
impl ClampServo for Board {
    fn set_clamp(&mut self, hold: bool, due: u64) -> u64 {
        self.pins.push(("clamp", hold, due));
        due + 3
    }
}
impl Outputs for Board {
    fn output_count(&self) -> u8 {
        1
    }
    fn set_output(&mut self, _: u8, high: bool, due: u64) -> u64 {
        self.pins.push(("out", high, due));
        due
    }
}
impl Inputs for Board {
    fn estop_active(&mut self) -> bool {
        self.estop
    }
    fn limit_switches(&mut self) -> u8 {
        self.limits
    }
}
impl Transmit for Board {
    fn transmit(&mut self, bytes: &[u8]) {
        self.out.extend_from_slice(bytes);
    }
}
impl Indicator for Board {
    fn shutdown(&mut self, reason: ShutdownReason, clock: u64) {
        self.shutdowns.push((reason, clock));
    }
}

/// The MCU and a minimal host on one manual clock (1 MHz: ticks = us).
struct Rig {
    fw: Firmware,
    board: Board,
    link: Link<16>,
    decoder: Decoder,
    inbox: Vec<McuMessage>,
    now: u64,
}

impl Rig {
    fn new(cfg: FirmwareConfig) -> Self {
        let mut r = Self {
            fw: Firmware::boot(cfg, 0),
            board: Board::default(),
            link: Link::new(),
            decoder: Decoder::new(),
            inbox: Vec::new(),
            now: 0,
        };
        let mut buf = [0u8; MAX_FRAME];
        let n = encode_reset(1, 0, &mut buf);
        r.write(&buf[..n]);
        r.send(HostMessage::Identify { protocol_version: 2 });
        r.send(HostMessage::ClearShutdown);
        r
    }

    fn ready() -> Self {
        let mut r = Self::new(config());
        r.send(HostMessage::Schedule {
            clock: 0,
            action: Action::EnableDrivers { on: true },
        });
        r
    }

    fn write(&mut self, bytes: &[u8]) {
        self.fw.receive(bytes, self.now, &mut self.board);
        self.fw.advance(self.now, &mut self.board);
        self.collect();
    }

    fn send(&mut self, msg: HostMessage) -> u8 {
        let seq = self.link.next_seq();
        let mut buf = [0u8; MAX_FRAME];
        let n = self
            .link
            .send(&message::encode(&msg).expect("fits"), self.now, &mut buf)
            .expect("window");
        self.write(&buf[..n]);
        seq
    }

    fn collect(&mut self) {
        for b in std::mem::take(&mut self.board.out) {
            if let Some(Ok(f)) = self.decoder.push(b) {
                if let Received::Data(p) = self.link.receive(&f, self.now) {
                    self.inbox.push(message::decode(p).expect("valid MCU message"));
                }
            }
        }
        let mut buf = [0u8; MAX_FRAME];
        while let Some(n) = self.link.poll(self.now, &mut buf) {
            self.fw.receive(&buf[..n], self.now, &mut self.board);
        }
    }

    /// Lets time pass to `t` with the host silent, waking at every deadline.
    fn run_to(&mut self, t: u64) {
        while let Some(w) = self.fw.next_wake().filter(|&w| w <= t) {
            self.now = w.max(self.now);
            self.fw.advance(self.now, &mut self.board);
            self.collect();
        }
        self.now = t;
        self.fw.advance(t, &mut self.board);
        self.collect();
    }

    /// As `run_to`, with a heartbeat every 50 ms.
    fn beat_to(&mut self, t: u64) {
        while self.now + 50_000 < t {
            let n = self.now + 50_000;
            self.run_to(n);
            self.send(HostMessage::Heartbeat);
        }
        self.run_to(t);
    }
}

fn config() -> FirmwareConfig {
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.axes[Axis::Reel].queue_capacity = 16;
    cfg
}

fn q(axis: Axis, dir: Direction, interval: u32, count: u16, add: i32, more: bool) -> HostMessage {
    HostMessage::QueueStep {
        axis,
        dir,
        interval,
        count,
        add,
        more,
    }
}

#[test]
fn boots_shut_down_with_drivers_off_and_the_clamp_holding() {
    let mut r = Rig::new(config());
    assert!(r.fw.clamp_hold() && !r.fw.drivers_on());
    match r.inbox[0] {
        McuMessage::Identify {
            protocol_version,
            shutdown,
            receive_window,
            ..
        } => {
            assert_eq!(
                (protocol_version, shutdown, receive_window),
                (2, Some(ShutdownReason::Reset), 16)
            );
        }
        ref other => panic!("expected Identify, got {other:?}"),
    }
    assert_eq!(r.fw.shutdown_reason(), None, "cleared");
    r.send(HostMessage::Identify { protocol_version: 2 });
    assert!(matches!(
        r.inbox.last(),
        Some(McuMessage::Identify { shutdown: None, .. })
    ));
}

#[test]
fn steps_execute_exactly_at_their_clock_times() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 100_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 1000, 5, 10, true));
    r.send(q(Axis::Reel, Direction::Backward, 2000, 2, 0, false));
    r.beat_to(200_000);
    let got: Vec<(bool, u64)> = r.board.steps.iter().map(|s| (s.1, s.2)).collect();
    // 100000 + 1000, +1010, +1020, +1030, +1040, then +2000, +2000.
    let want = [
        (true, 101_000),
        (true, 102_010),
        (true, 103_030),
        (true, 104_060),
        (true, 105_100),
        (false, 107_100),
        (false, 109_100),
    ];
    assert_eq!(got, want);
    assert_eq!(r.fw.position(Axis::Reel), 3);
    assert_eq!(
        r.fw.shutdown_reason(),
        None,
        "a final segment with more = false just stops"
    );
}

#[test]
fn watchdog_stops_all_motion_at_the_timeout_and_not_a_step_later() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: 1_000,
    });
    r.send(q(Axis::MainShaft, Direction::Forward, 100, 60_000, 0, true));
    let last_frame = r.now;
    r.run_to(2_000_000);
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::HeartbeatTimeout));
    let last_step = r.board.steps.last().expect("stepped").2;
    assert!(
        last_step <= last_frame + 250_000 && last_step > last_frame + 249_800,
        "last step {last_step}"
    );
    assert!(r.inbox.iter().any(|m| matches!(m,
        McuMessage::Shutdown { reason: ShutdownReason::HeartbeatTimeout, clock } if *clock == last_frame + 250_000)));
    assert!(
        r.board.pins.contains(&("drivers", false, last_frame + 250_000)),
        "drivers off at the shutdown"
    );
}

#[test]
fn timed_actions_run_at_their_clock_and_report_when_the_output_changed() {
    let mut r = Rig::ready();
    r.send(HostMessage::Schedule {
        clock: 80_000,
        action: Action::Clamp { hold: false },
    });
    r.send(HostMessage::Schedule {
        clock: 40_000,
        action: Action::Output { index: 0, high: true },
    });
    r.beat_to(100_000);
    assert!(r.board.pins.contains(&("clamp", false, 80_000)));
    assert!(r.board.pins.contains(&("out", true, 40_000)));
    assert!(r.inbox.contains(&McuMessage::ActionRan {
        action: Action::Clamp { hold: false },
        scheduled: 80_000,
        clock: 80_003,
    }));
    assert!(!r.fw.clamp_hold());
}

#[test]
fn a_cancelled_action_does_not_run_and_the_others_do() {
    let mut r = Rig::ready();
    let release = Action::Clamp { hold: false };
    r.send(HostMessage::Schedule {
        clock: 80_000,
        action: release,
    });
    r.send(HostMessage::Schedule {
        clock: 90_000,
        action: Action::Output { index: 0, high: true },
    });
    r.send(HostMessage::CancelAction { action: release });
    r.beat_to(100_000);
    assert!(r.fw.clamp_hold(), "the release was cancelled");
    assert!(r.board.pins.contains(&("out", true, 90_000)));
    assert!(!r
        .inbox
        .iter()
        .any(|m| matches!(m, McuMessage::ActionRan { action, .. } if *action == release)));
}

#[test]
fn a_step_with_the_drivers_off_shuts_down() {
    let mut r = Rig::new(config());
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 10_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 1000, 5, 0, false));
    r.beat_to(20_000);
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::DriversOff));
    assert!(r.board.steps.is_empty(), "no step without drivers");
}

#[test]
fn the_drivers_come_on_at_their_clock_before_the_first_step() {
    let mut r = Rig::new(config());
    r.send(HostMessage::Schedule {
        clock: 10_500,
        action: Action::EnableDrivers { on: true },
    });
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 10_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 1000, 5, 0, false));
    r.beat_to(20_000);
    assert_eq!(r.fw.shutdown_reason(), None);
    assert_eq!(r.board.steps.first().map(|s| s.2), Some(11_000));
}

#[test]
fn telemetry_lies_on_a_fixed_grid_with_positions_at_the_sample_clock() {
    let mut r = Rig::ready();
    let start = r.now;
    r.send(HostMessage::ConfigureTelemetry { period_ticks: 1_000 });
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: start + 10_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 700, 100, 0, false));
    // Irregular wake-ups: the grid must not drift with them.
    let mut t = r.now;
    for k in 0..300u64 {
        t += 333 + (k * 7919) % 900;
        r.run_to(t);
        if k % 40 == 0 {
            r.send(HostMessage::Heartbeat);
        }
    }
    let samples: Vec<(u64, i32)> = r
        .inbox
        .iter()
        .filter_map(|m| match m {
            McuMessage::Telemetry { clock, position, .. } => Some((*clock, position[Axis::Reel])),
            _ => None,
        })
        .collect();
    assert!(samples.len() > 150);
    for (k, &(c, pos)) in samples.iter().enumerate() {
        assert_eq!(c, start + 1_000 * k as u64, "sample {k} on the grid");
        let steps = (0..100u64).filter(|i| start + 10_000 + 700 * (i + 1) <= c).count() as i32;
        assert_eq!(pos, steps, "position at clock {c}");
    }
}

#[test]
fn each_fail_safe_shuts_down_with_its_reason_and_motion_is_then_refused() {
    let cases: Vec<(Vec<HostMessage>, ShutdownReason)> = vec![
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 0,
                },
                q(Axis::Reel, Direction::Forward, 1000, 10, 0, false),
            ],
            ShutdownReason::SegmentInPast,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(Axis::Reel, Direction::Forward, 1000, 10, 0, true),
            ],
            ShutdownReason::QueueUnderrun,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(Axis::Reel, Direction::Forward, 1000, 30_000, 0, false),
            ],
            ShutdownReason::PositionLimit,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(Axis::Reel, Direction::Forward, 49, 10, 0, false),
            ],
            ShutdownReason::StepRate,
        ),
        (
            vec![q(Axis::Reel, Direction::Forward, 1000, 0, 0, false)],
            ShutdownReason::EmptySegment,
        ),
        (
            vec![q(Axis::Slider, Direction::Forward, 1000, 1, 0, false)],
            ShutdownReason::AxisAbsent,
        ),
        (
            vec![HostMessage::Schedule {
                clock: 10,
                action: Action::Clamp { hold: false },
            }],
            ShutdownReason::ActionInPast,
        ),
        (vec![HostMessage::EmergencyStop], ShutdownReason::EmergencyStop),
    ];
    for (msgs, want) in cases {
        let mut r = Rig::ready();
        r.beat_to(50_000);
        for m in msgs {
            r.send(m);
        }
        r.beat_to(150_000);
        assert_eq!(r.fw.shutdown_reason(), Some(want));
        assert!(!r.fw.drivers_on(), "{want:?}: drivers off");
        let seq = r.send(q(Axis::Reel, Direction::Forward, 1000, 1, 0, false));
        assert!(
            r.inbox.contains(&McuMessage::Refused {
                seq,
                command: 4,
                reason: RefuseReason::ShutDown
            }),
            "{want:?}: motion refused while shut down, naming the frame"
        );
    }
}

#[test]
fn exactly_the_maximum_step_rate_is_allowed() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 10_000,
    });
    // 1 MHz / 20 kHz = 50 ticks.
    r.send(q(Axis::Reel, Direction::Forward, 50, 100, 0, false));
    r.beat_to(30_000);
    assert_eq!(r.fw.shutdown_reason(), None);
    assert_eq!(r.fw.position(Axis::Reel), 100);
}

#[test]
fn queue_overflow_shuts_down() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 1_000_000,
    });
    for _ in 0..17 {
        r.send(q(Axis::Reel, Direction::Forward, 1000, 1, 0, true));
    }
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::QueueOverflow));
}

#[test]
fn halt_stops_one_axis_after_its_last_step_and_reset_step_clock_then_works() {
    let mut r = Rig::ready();
    for axis in [Axis::Reel, Axis::MainShaft] {
        r.send(HostMessage::ResetStepClock { axis, clock: 1_000 });
        r.send(q(axis, Direction::Forward, 1000, 1000, 0, true));
    }
    r.beat_to(20_500);
    r.send(HostMessage::Halt { axis: Axis::Reel });
    r.beat_to(40_500);
    assert_eq!((r.fw.position(Axis::Reel), r.fw.position(Axis::MainShaft)), (19, 39));
    assert_eq!(r.fw.shutdown_reason(), None, "a halt is not a shutdown");
    let seq = r.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: 0,
    });
    assert!(r.inbox.contains(&McuMessage::Refused {
        seq,
        command: 3,
        reason: RefuseReason::AxisBusy
    }));
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 50_000,
    });
    r.send(q(Axis::Reel, Direction::Backward, 1000, 4, 0, false));
    r.beat_to(60_000);
    assert_eq!(r.fw.position(Axis::Reel), 15);
}

#[test]
fn the_estop_input_and_limit_switches_shut_down_at_once() {
    let mut r = Rig::ready();
    r.board.estop = true;
    r.beat_to(1_000);
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::EStopInput));
    let seq = r.send(HostMessage::ClearShutdown);
    assert!(r.inbox.contains(&McuMessage::Refused {
        seq,
        command: 7,
        reason: RefuseReason::EStopActive
    }));
    r.board.estop = false;
    r.send(HostMessage::ClearShutdown);
    assert_eq!(r.fw.shutdown_reason(), None);
    r.board.limits = 0b100; // the slider is not fitted: ignored
    r.beat_to(2_000);
    assert_eq!(r.fw.shutdown_reason(), None);
    r.board.limits = 0b001;
    r.beat_to(3_000);
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::LimitSwitch));
}

#[test]
fn a_link_reset_during_motion_shuts_down_and_starts_a_fresh_session() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 10_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 1000, 100, 0, false));
    r.beat_to(20_000);
    // A new host: fresh link, seq 0.
    r.link = Link::new();
    r.decoder = Decoder::new();
    let mut buf = [0u8; MAX_FRAME];
    let n = encode_reset(9, 0, &mut buf);
    r.write(&buf[..n]);
    r.inbox.clear();
    r.send(HostMessage::Identify { protocol_version: 2 });
    assert!(matches!(
        r.inbox[0],
        McuMessage::Identify {
            shutdown: Some(ShutdownReason::SessionReset),
            ..
        }
    ));
}

#[test]
fn the_mcu_stops_motion_when_the_host_stops_acknowledging_but_keeps_acking_it() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::MainShaft,
        clock: 10_000,
    });
    r.send(q(Axis::MainShaft, Direction::Forward, 1000, 10_000, 0, false));
    // Telemetry the host will not acknowledge: from now on it reads nothing
    // but the acks of its own heartbeats.
    r.send(HostMessage::ConfigureTelemetry { period_ticks: 20_000 });
    let mut acks = Vec::new();
    for k in 0..60u64 {
        r.now += 50_000;
        let mut buf = [0u8; MAX_FRAME];
        let n = r
            .link
            .send(
                &message::encode(&HostMessage::Heartbeat).expect("fits"),
                r.now,
                &mut buf,
            )
            .expect("window");
        r.fw.receive(&buf[..n], r.now, &mut r.board);
        r.fw.advance(r.now, &mut r.board);
        let out = std::mem::take(&mut r.board.out);
        for mut f in out.iter().filter_map(|&b| r.decoder.push(b)).flatten() {
            acks.push((k, f.ack));
            f.payload.clear();
            let _ = r.link.receive(&f, r.now);
        }
    }
    assert_eq!(r.fw.shutdown_reason(), Some(ShutdownReason::LinkDead));
    let last = acks.iter().rev().find(|a| a.0 >= 55).expect("acks late in the run");
    assert_eq!(
        last.1,
        r.link.next_seq(),
        "every heartbeat acknowledged, even after the link died"
    );
}

#[test]
fn a_burst_of_host_frames_is_handled_a_few_per_advance_and_the_alarm_says_at_once() {
    let mut r = Rig::ready();
    let mut bytes = Vec::new();
    let mut buf = [0u8; MAX_FRAME];
    for _ in 0..10 {
        let p = message::encode(&HostMessage::GetClock).expect("fits");
        let n = r.link.send(&p, r.now, &mut buf).expect("window");
        bytes.extend_from_slice(&buf[..n]);
    }
    r.inbox.clear();
    r.fw.receive(&bytes, r.now, &mut r.board);
    r.fw.advance(r.now, &mut r.board);
    r.collect();
    let clocks = |r: &Rig| r.inbox.iter().filter(|m| matches!(m, McuMessage::Clock { .. })).count();
    assert_eq!(clocks(&r), 2, "two frames per advance");
    assert_eq!(r.fw.next_wake(), Some(0), "the rest at once");
    let now = r.now;
    r.run_to(now);
    assert_eq!(clocks(&r), 10, "all handled, in order, at the same clock");
}

#[test]
fn replace_after_keeps_exactly_the_steps_at_or_before_the_cut_and_the_next_segment_follows_on() {
    // (forward, interval, count, add), from clock 10_000.
    let segs = [(true, 900u32, 20u16, 5i32), (true, 1000, 30, -3), (false, 1200, 10, 0)];
    let mut reference = Vec::new();
    let (mut t, mut pos) = (10_000i64, 0i32);
    for &(fwd, iv, n, add) in &segs {
        let mut iv = i64::from(iv);
        for _ in 0..n {
            t += iv;
            iv += i64::from(add);
            pos += if fwd { 1 } else { -1 };
            reference.push((t as u64, pos));
        }
    }
    let at = |k: usize| reference[k].0;
    // A cut before the first step, inside each segment, exactly on a step, after the end.
    for cut in [10_500, at(7) + 1, at(19), at(35) - 1, at(55), at(59) + 10_000] {
        let mut r = Rig::ready();
        r.send(HostMessage::ResetStepClock {
            axis: Axis::Reel,
            clock: 10_000,
        });
        for (i, &(fwd, iv, n, add)) in segs.iter().enumerate() {
            let dir = if fwd { Direction::Forward } else { Direction::Backward };
            r.send(q(Axis::Reel, dir, iv, n, add, i + 1 < segs.len()));
        }
        // Sent while the axis still moves (an idle axis needs ResetStepClock instead).
        r.beat_to(cut.saturating_sub(5_000).min(at(55)).max(r.now));
        r.send(HostMessage::ReplaceAfter {
            axis: Axis::Reel,
            clock: cut,
        });
        let kept: Vec<(u64, i32)> = reference.iter().copied().filter(|s| s.0 <= cut).collect();
        let (last, p) = kept.last().copied().unwrap_or((10_000, 0));
        assert!(
            r.inbox.contains(&McuMessage::Replaced {
                axis: Axis::Reel,
                last_step_clock: last,
                position: p,
            }),
            "cut {cut}: {:?}",
            r.inbox
        );
        r.send(q(Axis::Reel, Direction::Backward, 500, 5, 0, false));
        r.beat_to(cut.max(last) + 200_000);
        let steps: Vec<u64> = r
            .board
            .steps
            .iter()
            .filter(|s| s.0 == Axis::Reel)
            .map(|s| s.2)
            .collect();
        let want: Vec<u64> = kept
            .iter()
            .map(|s| s.0)
            .chain((1..=5).map(|k| last + 500 * k))
            .collect();
        assert_eq!(steps, want, "cut {cut}");
        assert_eq!(r.fw.position(Axis::Reel), p - 5);
        assert_eq!(r.fw.shutdown_reason(), None, "cut {cut}");
    }
}

#[test]
fn replace_after_less_than_a_millisecond_ahead_is_refused_and_the_plan_runs_on() {
    let mut r = Rig::ready();
    r.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: 10_000,
    });
    r.send(q(Axis::Reel, Direction::Forward, 1000, 50, 0, false));
    r.beat_to(20_000);
    let seq = r.send(HostMessage::ReplaceAfter {
        axis: Axis::Reel,
        clock: r.now + 999,
    });
    assert!(r.inbox.contains(&McuMessage::Refused {
        seq,
        command: 12,
        reason: RefuseReason::TooLate
    }));
    r.beat_to(100_000);
    assert_eq!(r.fw.position(Axis::Reel), 50);
}
