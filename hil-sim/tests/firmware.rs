//! The emulated firmware against the spec: handshake, step-exact execution,
//! and every fail-safe. Bytes go through the real framing and link layers.

use firmware_protocol::frame::Decoder;
use firmware_protocol::link::{Link, Received};
use firmware_protocol::message::{self, Axis, AxisCaps, Direction, HostMessage, McuMessage, ShutdownReason};
use firmware_protocol::MAX_FRAME;
use hil_sim::firmware::{Firmware, FirmwareConfig, RECEIVE_WINDOW};

const HZ: u32 = 1_000_000;

fn caps(max_position: i32) -> AxisCaps {
    AxisCaps {
        present: true,
        steps_per_unit: 40_000.0,
        max_step_rate_hz: 20_000,
        queue_capacity: 16,
        min_position: -max_position,
        max_position,
    }
}

fn config() -> FirmwareConfig {
    FirmwareConfig {
        clock_hz: HZ,
        heartbeat_timeout_ms: 250,
        firmware_version: 1,
        axes: [caps(20_000), caps(1 << 30), caps(1000)],
    }
}

/// A minimal host: its own link endpoint talking straight to the firmware.
struct Host {
    link: Link<8>,
    decoder: Decoder,
    inbox: Vec<McuMessage>,
}

impl Host {
    fn new() -> Self {
        Self {
            link: Link::new(),
            decoder: Decoder::new(),
            inbox: Vec::new(),
        }
    }

    fn send(&mut self, fw: &mut Firmware, msg: HostMessage, now: u64) {
        let mut buf = [0u8; MAX_FRAME];
        let n = self
            .link
            .send(&message::encode(&msg).expect("fits"), now, &mut buf)
            .expect("window");
        fw.receive(&buf[..n], now);
        self.collect(fw, now);
    }

    fn collect(&mut self, fw: &mut Firmware, now: u64) {
        let bytes = fw.take_output();
        for b in bytes {
            if let Some(Ok(f)) = self.decoder.push(b) {
                if let Received::Data(p) = self.link.receive(&f, now) {
                    self.inbox.push(message::decode(p).expect("valid MCU message"));
                }
            }
        }
        // Acknowledge what came in, as a real host would.
        let mut buf = [0u8; MAX_FRAME];
        while let Ok(Some(n)) = self.link.poll(now, &mut buf) {
            fw.receive(&buf[..n], now);
        }
    }

    fn advance(&mut self, fw: &mut Firmware, now: u64) {
        fw.advance(now);
        self.collect(fw, now);
    }
}

fn started() -> (Firmware, Host) {
    let mut fw = Firmware::boot(config(), 0);
    let mut host = Host::new();
    host.send(&mut fw, HostMessage::Identify { protocol_version: 1 }, 10);
    host.send(&mut fw, HostMessage::ClearShutdown, 20);
    (fw, host)
}

#[test]
fn boot_reports_reset_then_identifies() {
    let (fw, host) = started();
    assert_eq!(
        host.inbox[0],
        McuMessage::Shutdown {
            reason: ShutdownReason::Reset,
            clock: 0
        }
    );
    match host.inbox[1] {
        McuMessage::Identify {
            clock_hz,
            receive_window,
            heartbeat_timeout_ms,
            axes,
            ..
        } => {
            assert_eq!(
                (clock_hz, receive_window, heartbeat_timeout_ms),
                (HZ, RECEIVE_WINDOW, 250)
            );
            assert_eq!(axes[0].max_position, 20_000);
        }
        other => panic!("expected Identify, got {other:?}"),
    }
    assert_eq!(fw.shutdown_reason(), None);
}

#[test]
fn steps_execute_exactly_at_their_clock_times() {
    let (mut fw, mut host) = started();
    fw.axis_mut(0).log = Some(Vec::new());
    host.send(
        &mut fw,
        HostMessage::ResetStepClock {
            axis: Axis::Reel,
            clock: 100_000,
        },
        30,
    );
    host.send(
        &mut fw,
        HostMessage::QueueStep {
            axis: Axis::Reel,
            dir: Direction::Forward,
            interval: 1000,
            count: 5,
            add: 10,
            more: true,
        },
        40,
    );
    host.send(
        &mut fw,
        HostMessage::QueueStep {
            axis: Axis::Reel,
            dir: Direction::Backward,
            interval: 2000,
            count: 2,
            add: 0,
            more: false,
        },
        50,
    );
    for t in (0..200_000).step_by(10_000) {
        host.send(&mut fw, HostMessage::Heartbeat, t + 60);
    }
    let log = fw.axis(0).log.clone().expect("log");
    // 100000 + 1000, +1010, +1020, +1030, +1040, then +2000, +2000.
    let want = [
        (101_000, 1),
        (102_010, 2),
        (103_030, 3),
        (104_060, 4),
        (105_100, 5),
        (107_100, 4),
        (109_100, 3),
    ];
    assert_eq!(log, want);
    assert_eq!(
        fw.shutdown_reason(),
        None,
        "a final segment with more = false just stops"
    );
}

#[test]
fn watchdog_stops_all_motion_250_ms_after_the_last_host_frame() {
    let (mut fw, mut host) = started();
    fw.axis_mut(1).log = Some(Vec::new());
    host.send(
        &mut fw,
        HostMessage::ResetStepClock {
            axis: Axis::MainShaft,
            clock: 1_000,
        },
        30,
    );
    for _ in 0..10 {
        host.send(
            &mut fw,
            HostMessage::QueueStep {
                axis: Axis::MainShaft,
                dir: Direction::Forward,
                interval: 100,
                count: 60_000,
                add: 0,
                more: true,
            },
            40,
        );
    }
    // The host falls silent after t = 40 us.
    host.advance(&mut fw, 2_000_000);
    assert_eq!(fw.shutdown_reason(), Some(ShutdownReason::HeartbeatTimeout));
    let last_step = fw
        .axis(1)
        .log
        .as_ref()
        .and_then(|l| l.last().copied())
        .expect("stepped")
        .0;
    assert!(last_step <= 40 + 250_000, "last step at {last_step} us");
    assert!(last_step >= 250_000 - 200, "it moved until the timeout: {last_step}");
    assert!(host.inbox.iter().any(
        |m| matches!(m, McuMessage::Shutdown { reason: ShutdownReason::HeartbeatTimeout, clock } if *clock == 250_040)
    ));
}

#[test]
fn each_fail_safe_shuts_down_with_its_reason() {
    type Case = (Vec<HostMessage>, u64, ShutdownReason);
    let q = |interval, count, more| HostMessage::QueueStep {
        axis: Axis::Reel,
        dir: Direction::Forward,
        interval,
        count,
        add: 0,
        more,
    };
    let cases: Vec<Case> = vec![
        // First step at clock 1000, but the segment arrives at 50_000.
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 0,
                },
                q(1000, 10, false),
            ],
            50_000,
            ShutdownReason::SegmentInPast,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(1000, 10, true),
            ],
            50_000,
            ShutdownReason::QueueUnderrun,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(1000, 30_000, false),
            ],
            50_000,
            ShutdownReason::LimitViolation,
        ),
        (
            vec![
                HostMessage::ResetStepClock {
                    axis: Axis::Reel,
                    clock: 60_000,
                },
                q(10, 10, false),
            ],
            50_000,
            ShutdownReason::LimitViolation,
        ),
        (vec![HostMessage::EmergencyStop], 50_000, ShutdownReason::EmergencyStop),
    ];
    for (msgs, at, want) in cases {
        let (mut fw, mut host) = started();
        for m in msgs {
            host.send(&mut fw, m, at);
        }
        host.send(&mut fw, HostMessage::Heartbeat, at + 100_000);
        assert_eq!(fw.shutdown_reason(), Some(want));
        assert!(!fw.axis(0).is_busy(), "{want:?}: motion cancelled");
        host.send(&mut fw, q(1000, 1, false), at + 100_100);
        assert!(
            host.inbox.contains(&McuMessage::Refused {
                reason: ShutdownReason::ShutDown
            }),
            "{want:?}: motion refused while shut down"
        );
    }
}

#[test]
fn queue_overflow_is_refused() {
    let (mut fw, mut host) = started();
    host.send(
        &mut fw,
        HostMessage::ResetStepClock {
            axis: Axis::Reel,
            clock: 1_000_000,
        },
        30,
    );
    for _ in 0..17 {
        host.send(
            &mut fw,
            HostMessage::QueueStep {
                axis: Axis::Reel,
                dir: Direction::Forward,
                interval: 1000,
                count: 1,
                add: 0,
                more: true,
            },
            40,
        );
    }
    assert_eq!(fw.shutdown_reason(), Some(ShutdownReason::QueueOverflow));
}

#[test]
fn halt_stops_one_axis_at_its_last_step_without_a_shutdown() {
    let (mut fw, mut host) = started();
    fw.axis_mut(0).log = Some(Vec::new());
    fw.axis_mut(1).log = Some(Vec::new());
    for axis in [Axis::Reel, Axis::MainShaft] {
        host.send(&mut fw, HostMessage::ResetStepClock { axis, clock: 1_000 }, 30);
        host.send(
            &mut fw,
            HostMessage::QueueStep {
                axis,
                dir: Direction::Forward,
                interval: 1_000,
                count: 100,
                add: 0,
                more: true,
            },
            40,
        );
    }
    host.advance(&mut fw, 10_500);
    host.send(&mut fw, HostMessage::Halt { axis: Axis::Reel }, 10_600);
    for t in (10_700..60_000).step_by(5_000) {
        host.send(&mut fw, HostMessage::Heartbeat, t);
    }
    host.advance(&mut fw, 60_000);
    let reel = fw.axis(0).log.clone().expect("log");
    let shaft = fw.axis(1).log.clone().expect("log");
    assert_eq!(
        reel.last(),
        Some(&(10_000, 9)),
        "the reel stops at its last executed step"
    );
    assert_eq!(fw.axis(0).queue_depth(), 0);
    assert_eq!(shaft.len(), 59, "the shaft keeps stepping");
    assert_eq!(fw.shutdown_reason(), None, "a halt is not a shutdown");
    // The halted axis takes new segments from its last step time.
    host.send(
        &mut fw,
        HostMessage::ResetStepClock {
            axis: Axis::Reel,
            clock: 61_000,
        },
        60_100,
    );
    host.send(
        &mut fw,
        HostMessage::QueueStep {
            axis: Axis::Reel,
            dir: Direction::Backward,
            interval: 1_000,
            count: 2,
            add: 0,
            more: false,
        },
        60_200,
    );
    host.advance(&mut fw, 70_000);
    let reel = fw.axis(0).log.clone().expect("log");
    assert_eq!(&reel[reel.len() - 2..], &[(62_000, 8), (63_000, 7)]);
}
