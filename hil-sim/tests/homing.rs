//! Homing against a switch (spec section 6.1) on the simulated board: the
//! found path the conformance suite cannot close a switch for. The board's
//! reel switch closes at true position -100 steps or below.

use firmware_core::FirmwareConfig;
use firmware_protocol::message::{Action, Axis, Direction, HostMessage, McuMessage, ShutdownReason};
use hil_sim::inprocess::InProcess;
use tetherlab::conformance::Probe;

#[test]
fn homing_finds_the_switch_leaves_it_and_sets_zero_without_a_shutdown() {
    let mut t = InProcess::boot(FirmwareConfig::paper_rig());
    t.board.home_switch_at[0] = Some(-100);
    let mut p = Probe::new(&mut t);
    let id = p.connect().expect("connect");
    p.send(HostMessage::ClearShutdown).expect("send");
    p.send(HostMessage::Schedule {
        clock: 0,
        action: Action::EnableDrivers { on: true },
    })
    .expect("send");
    let interval = (1e-3 * f64::from(id.clock_hz)) as u32;
    p.send(HostMessage::Home {
        axis: Axis::Reel,
        dir: Direction::Backward,
        interval,
        max_steps: 1000,
    })
    .expect("send");
    let m = p
        .expect("Homed", 5.0, |m| {
            matches!(m, McuMessage::Homed { .. } | McuMessage::Shutdown { .. })
        })
        .expect("homed");
    // 100 steps onto the switch, 1 back off it.
    assert!(
        matches!(
            m,
            McuMessage::Homed {
                axis: Axis::Reel,
                found: true,
                steps: 101,
                ..
            }
        ),
        "{m:?}"
    );
    p.send(HostMessage::ConfigureTelemetry {
        period_ticks: interval * 5,
    })
    .expect("send");
    let tel = p
        .expect("telemetry", 1.0, |m| matches!(m, McuMessage::Telemetry { .. }))
        .expect("telemetry");
    let McuMessage::Telemetry {
        position,
        limit_switches,
        ..
    } = tel
    else {
        unreachable!()
    };
    assert_eq!(
        position[firmware_protocol::message::Axis::Reel],
        0,
        "the position where the switch opened is 0"
    );
    assert_eq!(limit_switches & 1, 0, "the axis rests off its switch");
    // Back onto the switch with a segment: that is a limit-switch shutdown again.
    let c = p.mcu_clock().expect("clock");
    p.send(HostMessage::ResetStepClock {
        axis: Axis::Reel,
        clock: c + 10 * u64::from(interval),
    })
    .expect("send");
    p.send(HostMessage::QueueStep {
        axis: Axis::Reel,
        dir: Direction::Backward,
        interval,
        count: 5,
        add: 0,
        more: false,
    })
    .expect("send");
    let s = p
        .expect("Shutdown", 1.0, |m| matches!(m, McuMessage::Shutdown { .. }))
        .expect("shutdown");
    assert!(
        matches!(
            s,
            McuMessage::Shutdown {
                reason: ShutdownReason::LimitSwitch,
                ..
            }
        ),
        "{s:?}"
    );
}
