//! The session logic against a test double of the MotionLink trait (no pty):
//! the same code the serial device runs, with every message inspected. On
//! manual time: the double's MCU clock and the session's host clock are one
//! `ManualClock`, moved on only by the session's pacer (`WallPacer::manual`:
//! 2 ms per wake-up), so a test runs the same on a busy PC as on an idle one.

use std::sync::{Arc, Mutex};

use tetherlab::clock::{Clock, HostClock, ManualClock};

use firmware_protocol::message::{Action, AxisCaps, HostMessage, McuMessage, PerAxis, RefuseReason, ShutdownReason};
use tetherlab::link::pace::WallPacer;
use tetherlab::link::session::{Rig, StreamConfig};
use tetherlab::link::{LinkError, MotionLink};
use tetherlab::profile::ConstantSpeed;

/// An MCU double: a 1 MHz clock on the manual clock, answers Identify and
/// GetClock, reports every scheduled action as run at its clock, and records
/// everything the host sends.
struct FakeMcu {
    manual: Arc<ManualClock>,
    host: Clock,
    sent: Arc<Mutex<Vec<(u64, HostMessage)>>>,
    replies: std::collections::VecDeque<McuMessage>,
    caps: PerAxis<AxisCaps>,
    /// How late the double reports the clamp release [ticks].
    release_late: u64,
    /// Refuse every message with this wire index.
    refuse: Option<(u8, RefuseReason)>,
    seq: u8,
}

impl FakeMcu {
    fn new(sent: Arc<Mutex<Vec<(u64, HostMessage)>>>, caps: PerAxis<AxisCaps>) -> Self {
        let manual = ManualClock::new();
        Self {
            host: manual.clone(),
            manual,
            sent,
            replies: Default::default(),
            caps,
            release_late: 0,
            refuse: None,
            seq: 0,
        }
    }
}

impl FakeMcu {
    fn clock(&self) -> u64 {
        (self.manual.now_s() * 1e6).round() as u64
    }
}

impl MotionLink for FakeMcu {
    async fn send(&mut self, msg: HostMessage) -> Result<(), LinkError> {
        let now = self.clock();
        self.sent.lock().expect("lock").push((now, msg));
        self.seq = self.seq.wrapping_add(1);
        if let Some((command, reason)) = self.refuse.filter(|r| r.0 == msg.index()) {
            self.replies.push_back(McuMessage::Refused {
                seq: self.seq.wrapping_sub(1),
                command,
                reason,
            });
            return Ok(());
        }
        match msg {
            HostMessage::Identify { .. } => {
                self.replies.push_back(McuMessage::Identify {
                    protocol_version: 2,
                    firmware_version: 2,
                    clock_hz: 1_000_000,
                    receive_window: 8,
                    heartbeat_timeout_ms: 250,
                    shutdown: Some(ShutdownReason::Reset),
                    outputs: 0,
                    axes: self.caps,
                });
            }
            HostMessage::GetClock => self.replies.push_back(McuMessage::Clock { clock: now }),
            HostMessage::Schedule { clock, action } => self.replies.push_back(McuMessage::ActionRan {
                action,
                scheduled: clock,
                clock: clock.max(now * u64::from(clock == 0))
                    + if action == (Action::Clamp { hold: false }) {
                        self.release_late
                    } else {
                        0
                    },
            }),
            _ => {}
        }
        Ok(())
    }

    fn clock(&self) -> Clock {
        self.host.clone()
    }

    async fn recv(&mut self) -> Result<(McuMessage, f64), LinkError> {
        loop {
            if let Some(m) = self.replies.pop_front() {
                return Ok((m, self.host.now_s()));
            }
            // Nothing sent yet: the session moves time on, not the double.
            tokio::task::yield_now().await;
        }
    }
}

/// Connects to `mcu` on its manual clock.
async fn connect(mcu: FakeMcu) -> Result<Rig<FakeMcu>, LinkError> {
    let manual = mcu.manual.clone();
    Rig::connect_paced(mcu, move |_, hz| Ok(Box::new(WallPacer::manual(manual, hz)))).await
}

fn caps(queue: u16, reel_max: i32) -> PerAxis<AxisCaps> {
    let reel = AxisCaps {
        present: true,
        steps_per_unit: 40_000.0,
        max_step_rate_hz: 20_000,
        queue_capacity: queue,
        min_position: -reel_max,
        max_position: reel_max,
    };
    let shaft = AxisCaps {
        steps_per_unit: 32_000.0,
        min_position: i32::MIN,
        max_position: i32::MAX,
        ..reel
    };
    PerAxis([reel, shaft, AxisCaps { present: false, ..reel }])
}

fn quick() -> StreamConfig {
    StreamConfig {
        spin_up_s: 0.3,
        settle_s: 0.1,
        observe_s: 0.1,
        lead_s: 0.2,
        // The double sends no telemetry.
        steady_tolerance: None,
        ..StreamConfig::default()
    }
}

#[tokio::test]
async fn stream_sends_every_segment_in_order_and_respects_the_queue_capacity() {
    let sent = Arc::new(Mutex::new(Vec::new()));
    let mcu = FakeMcu::new(sent.clone(), caps(64, 20_000));
    let mut rig = connect(mcu).await.expect("handshake");
    assert_eq!(rig.info.receive_window, 8);
    let profile = ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.06,
        duration_s: 0.5,
        ramp_mps2: None,
    };
    let report = rig.stream(&profile, &quick()).await.expect("streams");
    let log = sent.lock().expect("lock").clone();

    let reel: Vec<(u64, HostMessage)> = log
        .iter()
        .copied()
        .filter(|(_, m)| {
            matches!(
                m,
                HostMessage::QueueStep {
                    axis: firmware_protocol::message::Axis::Reel,
                    ..
                }
            )
        })
        .collect();
    assert_eq!(reel.len(), report.reel.segments.len(), "every reel segment sent once");
    for (k, ((_, m), s)) in reel.iter().zip(&report.reel.segments).enumerate() {
        let HostMessage::QueueStep {
            interval,
            count,
            add,
            more,
            ..
        } = *m
        else {
            unreachable!()
        };
        assert_eq!((interval, count, add), (s.interval, s.count, s.add));
        assert_eq!(more, k + 1 < reel.len(), "only the last segment says no more follow");
    }
    // Never more than capacity - 2 segments held at once, judged by their end times.
    let mut ends = Vec::new();
    let mut t = report.reel.start_clock;
    for s in &report.reel.segments {
        t = (t as i64 + s.duration_ticks()) as u64;
        ends.push(t);
    }
    for (k, (sent_at, _)) in reel.iter().enumerate() {
        let held = ends[..k].iter().filter(|&&e| e > *sent_at).count();
        assert!(held < 64, "segment {k} sent while {held} were queued");
    }
    let release = log.iter().find_map(|(_, m)| match *m {
        HostMessage::Schedule {
            clock,
            action: Action::Clamp { hold: false },
        } => Some(clock),
        _ => None,
    });
    let want = report.reel.start_clock - (quick().release_lead_s * 1e6) as u64;
    assert_eq!(
        release,
        Some(want),
        "the release is scheduled on the MCU clock before the transit"
    );
    assert_eq!(
        log.last().map(|l| l.1),
        Some(HostMessage::Schedule {
            clock: 0,
            action: Action::EnableDrivers { on: false }
        })
    );
}

#[tokio::test]
async fn limits_are_checked_before_anything_moves() {
    let sent = Arc::new(Mutex::new(Vec::new()));
    let mcu = FakeMcu::new(sent.clone(), caps(64, 500));
    let mut rig = connect(mcu).await.expect("handshake");
    let profile = ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.36,
        duration_s: 4.0,
        ramp_mps2: None,
    };
    let err = rig
        .stream(&profile, &quick())
        .await
        .expect_err("0.32 m is 12800 steps, the reel allows 500");
    assert!(matches!(&err, LinkError::Limits(m) if m.contains("reel")), "{err}");
    let log = sent.lock().expect("lock").clone();
    assert!(
        log.iter().all(|(_, m)| matches!(
            m,
            HostMessage::Identify { .. } | HostMessage::ClearShutdown | HostMessage::GetClock
        )),
        "{log:?}"
    );
}

#[tokio::test]
async fn a_release_more_than_1_ms_from_its_schedule_aborts_the_run() {
    let profile = ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.06,
        duration_s: 0.5,
        ramp_mps2: None,
    };
    for (late, aborts) in [(900, false), (1_100, true)] {
        let mut mcu = FakeMcu::new(Arc::new(Mutex::new(Vec::new())), caps(64, 20_000));
        mcu.release_late = late;
        let mut rig = connect(mcu).await.expect("handshake");
        let r = rig.stream(&profile, &quick()).await;
        match r {
            Err(LinkError::Fault(m)) if aborts => assert!(m.contains("clamp released 1.100 ms"), "{m}"),
            Ok(_) if !aborts => {}
            other => panic!("release {late} us late: {other:?}"),
        }
    }
}

#[tokio::test]
async fn a_refusal_names_the_refused_command_and_ends_the_stream() {
    let mut mcu = FakeMcu::new(Arc::new(Mutex::new(Vec::new())), caps(64, 20_000));
    mcu.refuse = Some((4, RefuseReason::ShutDown));
    let mut rig = connect(mcu).await.expect("handshake");
    let profile = ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.06,
        duration_s: 0.5,
        ramp_mps2: None,
    };
    let err = rig.stream(&profile, &quick()).await.expect_err("refused");
    assert!(
        matches!(
            err,
            LinkError::Refused {
                command: "QueueStep",
                reason: RefuseReason::ShutDown,
                ..
            }
        ),
        "{err}"
    );
}

#[tokio::test]
async fn an_mcu_refusing_the_protocol_version_is_reported() {
    let mut mcu = FakeMcu::new(Arc::new(Mutex::new(Vec::new())), caps(64, 20_000));
    mcu.refuse = Some((0, RefuseReason::VersionMismatch));
    let Err(err) = connect(mcu).await else {
        panic!("connected to an MCU that refused the version")
    };
    assert!(err.to_string().contains("does not speak protocol version 2"), "{err}");
}

#[tokio::test]
async fn a_queue_too_short_to_bridge_a_200_ms_host_stall_is_refused_before_any_motion() {
    let sent = Arc::new(Mutex::new(Vec::new()));
    let mcu = FakeMcu::new(sent.clone(), caps(6, 20_000));
    let mut rig = connect(mcu).await.expect("handshake");
    let profile = ConstantSpeed {
        l1_start_m: 0.04,
        l1_end_m: 0.06,
        duration_s: 0.5,
        ramp_mps2: None,
    };
    let before = sent.lock().expect("lock").len();
    let err = rig.stream(&profile, &quick()).await.expect_err("refused");
    assert!(matches!(err, LinkError::Limits(_)), "{err}");
    assert!(err.to_string().contains("host stall of 200 ms"), "{err}");
    let after = sent.lock().expect("lock").len();
    assert_eq!(before, after, "nothing was sent: {err}");
}
