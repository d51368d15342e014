//! `tetherlab doctor`: the first contact with a motion controller, before
//! the first run. It connects, prints what the controller says it is,
//! measures its clock against the host's, checks the rig configuration
//! against it, toggles the clamp, reads the inputs and, on request, jogs
//! axes a few steps. One line per finding; it fails if any check fails.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use firmware_protocol::message::{Action, Axis, Direction, FaultFlags, HostMessage, McuMessage};

use tetherlab::clock::McuHz;
use tetherlab::daemon::experiment::steps_per_unit;
use tetherlab::daemon::ResolvedRig;
use tetherlab::link::serial::SerialLink;
use tetherlab::link::session::Rig;
use tetherlab::link::MotionLink;

/// Arguments of `tetherlab doctor`.
#[derive(Debug, Args)]
pub struct DoctorArgs {
    /// Serial device of the motion controller (default: the config's `serial.port`).
    #[arg(long)]
    port: Option<PathBuf>,
    /// Rig configuration to check against (default: the built-in paper rig).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Move an axis this many steps at 200 steps/s, e.g. `reel:+100`, `shaft:-50` (repeatable).
    #[arg(long, value_name = "AXIS:STEPS")]
    jog: Vec<String>,
}

type Link = Rig<SerialLink>;

/// Runs the checks.
pub fn run(a: DoctorArgs) -> anyhow::Result<()> {
    let rig = ResolvedRig::load(a.config.as_deref())?;
    let jogs = a.jog.iter().map(|j| parse_jog(j)).collect::<anyhow::Result<Vec<_>>>()?;
    let port = a.port.clone().unwrap_or_else(|| rig.port());
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async move {
        let link = SerialLink::open_at(&port, rig.config.serial.baud)?;
        let mut mcu = tokio::time::timeout(Duration::from_secs(10), Rig::connect(link))
            .await
            .context("no answer within 10 s")?
            .with_context(|| format!("no handshake with a motion controller on {}", port.display()))?;
        let mut failed = Vec::new();
        identify(&mut mcu, &port).await?;
        check_config(&mcu, &rig, &mut failed);
        clamp(&mut mcu, &mut failed).await?;
        inputs(&mut mcu).await?;
        for (axis, steps) in jogs {
            jog(&mut mcu, axis, steps, &mut failed).await?;
        }
        if !failed.is_empty() {
            bail!("doctor: {} check(s) failed: {}", failed.len(), failed.join("; "));
        }
        println!("doctor: every check passed on {}", port.display());
        Ok(())
    })
}

fn parse_jog(s: &str) -> anyhow::Result<(Axis, i32)> {
    let (axis, steps) = s
        .split_once(':')
        .with_context(|| format!("--jog {s}: expected AXIS:STEPS, e.g. reel:+100"))?;
    let axis = match axis {
        "reel" => Axis::Reel,
        "shaft" | "main-shaft" => Axis::MainShaft,
        "slider" => Axis::Slider,
        other => bail!("--jog {s}: unknown axis `{other}`: expected reel, shaft or slider"),
    };
    let steps: i32 = steps
        .trim_start_matches('+')
        .parse()
        .with_context(|| format!("--jog {s}: `{steps}` is not a whole number of steps"))?;
    if steps == 0 || steps.abs() > 2_000 {
        bail!("--jog {s}: expected 1 to 2000 steps either way");
    }
    Ok((axis, steps))
}

async fn identify(mcu: &mut Link, port: &std::path::Path) -> anyhow::Result<()> {
    // A second of clock samples on top of the handshake's, for the rate.
    for _ in 0..10 {
        tokio::time::sleep(Duration::from_millis(100)).await;
        mcu.sync_clock().await?;
    }
    let i = mcu.info;
    let rate = mcu.measured_clock_hz().unwrap_or(f64::NAN);
    println!(
        "controller on {}: protocol {}, firmware {}, window {} frames, watchdog {} ms",
        port.display(),
        firmware_protocol::PROTOCOL_VERSION,
        i.firmware_version,
        i.receive_window,
        i.heartbeat_timeout_ms
    );
    println!(
        "clock: {} Hz declared, {rate:.0} Hz against the host ({:+.3} %)",
        i.clock_hz,
        (rate / f64::from(i.clock_hz) - 1.0) * 100.0
    );
    if let Some(r) = i.shutdown_at_connect {
        println!("state at connect: shut down ({r:?}), cleared");
    }
    for (name, c) in ["reel", "main shaft", "slider"].iter().zip(i.axes) {
        if c.present {
            println!(
                "axis {name}: {} steps/unit, up to {} steps/s, {} segments queued at most, range {}..{} steps",
                c.steps_per_unit, c.max_step_rate_hz, c.queue_capacity, c.min_position, c.max_position
            );
        } else {
            println!("axis {name}: not fitted");
        }
    }
    Ok(())
}

fn check_config(mcu: &Link, rig: &ResolvedRig, failed: &mut Vec<String>) {
    let cfg = &rig.config;
    let axes = mcu.info.axes;
    for m in steps_per_unit(rig, &mcu.info) {
        let (field, configured, got) = (m.field, m.configured, m.mcu);
        if m.disagrees() {
            println!(
                "config: FAIL `{field}` = {configured}, the controller has {got} ({})",
                rig.origin
            );
            failed.push(format!("{field} = {configured}, the controller has {got}"));
        } else {
            println!("config: ok `{field}` = {configured}");
        }
    }
    if cfg.slider.enabled != axes[Axis::Slider].present {
        let want = if axes[Axis::Slider].present {
            "fitted"
        } else {
            "not fitted"
        };
        println!(
            "config: FAIL `slider.enabled` = {}, the controller's slider is {want}",
            cfg.slider.enabled
        );
        failed.push(format!("slider.enabled = {}", cfg.slider.enabled));
    }
}

/// The next message matching `pred` within `secs`; a shutdown or refusal is an error.
async fn expect(
    mcu: &mut Link,
    secs: f64,
    what: &str,
    pred: impl Fn(&McuMessage) -> bool,
) -> anyhow::Result<McuMessage> {
    let waiting = tetherlab::clock::Stopwatch::start();
    let patience = Duration::from_secs_f64(secs);
    loop {
        let (m, _) = tokio::time::timeout(waiting.left(patience), mcu.link_mut().recv())
            .await
            .with_context(|| format!("no {what} within {secs} s"))??;
        match m {
            McuMessage::Shutdown { reason, .. } => bail!("the controller shut down ({reason:?}) waiting for {what}"),
            McuMessage::Refused { command, reason, .. } => bail!(
                "the controller refused {} ({reason:?}) waiting for {what}",
                HostMessage::name_of(command)
            ),
            m if pred(&m) => return Ok(m),
            _ => {}
        }
    }
}

async fn clamp(mcu: &mut Link, failed: &mut Vec<String>) -> anyhow::Result<()> {
    let hz = f64::from(mcu.info.clock_hz);
    let mut report = Vec::new();
    for (hold, delay_s) in [(false, 0.1), (true, 0.6)] {
        let at = (mcu.mcu_now() + McuHz(hz).ticks_f(delay_s)).round() as u64;
        let action = Action::Clamp { hold };
        mcu.link_mut().send(HostMessage::Schedule { clock: at, action }).await?;
        let m = expect(
            mcu,
            delay_s + 1.0,
            "the clamp's report",
            |m| matches!(m, McuMessage::ActionRan { action: a, .. } if *a == action),
        )
        .await?;
        if let McuMessage::ActionRan { clock, .. } = m {
            let late_ms = McuHz(hz).secs(clock as f64 - at as f64) * 1e3;
            if late_ms.abs() > 1.0 {
                failed.push(format!("the clamp moved {late_ms:.3} ms from its schedule"));
            }
            report.push(format!(
                "{} {late_ms:+.3} ms from schedule",
                if hold { "held" } else { "released" }
            ));
        }
    }
    println!("clamp: {} (watch the servo move)", report.join(", "));
    Ok(())
}

async fn inputs(mcu: &mut Link) -> anyhow::Result<()> {
    let period = (0.02 * f64::from(mcu.info.clock_hz)) as u32;
    mcu.link_mut()
        .send(HostMessage::ConfigureTelemetry { period_ticks: period })
        .await?;
    let m = expect(mcu, 1.0, "telemetry", |m| matches!(m, McuMessage::Telemetry { .. })).await?;
    mcu.link_mut()
        .send(HostMessage::ConfigureTelemetry { period_ticks: 0 })
        .await?;
    if let McuMessage::Telemetry {
        faults,
        limit_switches,
        position,
        ..
    } = m
    {
        let estop = if faults & FaultFlags::ESTOP_INPUT != 0 {
            "PRESSED"
        } else {
            "released"
        };
        let sw: Vec<String> = ["reel", "shaft", "slider"]
            .iter()
            .enumerate()
            .map(|(i, n)| {
                format!(
                    "{n} {}",
                    if limit_switches & (1 << i) != 0 {
                        "CLOSED"
                    } else {
                        "open"
                    }
                )
            })
            .collect();
        println!("inputs: e-stop {estop}; limit switches: {}", sw.join(", "));
        println!(
            "positions: reel {} shaft {} slider {} steps",
            position[Axis::Reel],
            position[Axis::MainShaft],
            position[Axis::Slider]
        );
    }
    Ok(())
}

async fn jog(mcu: &mut Link, axis: Axis, steps: i32, failed: &mut Vec<String>) -> anyhow::Result<()> {
    let hz = f64::from(mcu.info.clock_hz);
    let period = McuHz(hz).ticks(0.02) as u32;
    let link = mcu.link_mut();
    link.send(HostMessage::ConfigureTelemetry { period_ticks: period })
        .await?;
    let start = match expect(mcu, 1.0, "telemetry", |m| matches!(m, McuMessage::Telemetry { .. })).await? {
        McuMessage::Telemetry { position, .. } => position[axis],
        _ => unreachable!("matched above"),
    };
    let now = mcu.mcu_now();
    let link = mcu.link_mut();
    link.send(HostMessage::Schedule {
        clock: 0,
        action: Action::EnableDrivers { on: true },
    })
    .await?;
    link.send(HostMessage::ResetStepClock {
        axis,
        clock: (now + McuHz(hz).ticks_f(0.05)).round() as u64,
    })
    .await?;
    let dir = if steps > 0 {
        Direction::Forward
    } else {
        Direction::Backward
    };
    let interval = (hz / 200.0) as u32;
    link.send(HostMessage::QueueStep {
        axis,
        dir,
        interval,
        count: steps.unsigned_abs() as u16,
        add: 0,
        more: false,
    })
    .await?;
    let secs = f64::from(steps.unsigned_abs()) / 200.0 + 1.0;
    let want = start + steps;
    let got = expect(mcu, secs, "the jog's end", |m| {
        matches!(m, McuMessage::Telemetry { position, queue_depth, .. } if position[axis] == want && queue_depth[axis] == 0)
    })
    .await;
    let link = mcu.link_mut();
    link.send(HostMessage::Schedule {
        clock: 0,
        action: Action::EnableDrivers { on: false },
    })
    .await?;
    link.send(HostMessage::ConfigureTelemetry { period_ticks: 0 }).await?;
    match got {
        Ok(_) => println!("jog {axis:?} {steps:+} steps: from {start} to {want}"),
        Err(e) => {
            println!("jog {axis:?} {steps:+} steps: FAIL {e:#}");
            failed.push(format!("jog {axis:?}: {e:#}"));
        }
    }
    Ok(())
}
