//! Placing the rig before a transit: homing an axis against its switch
//! (`Home`, spec section 6.1) and moving an idle axis to a position by a
//! trapezoidal move, both waited for on the MCU clock. In a lockstep
//! (`--fast` dry-run) the host sends while the simulated MCU waits at its
//! horizon and grants time step by step, so the result is the same in
//! every run.

use std::time::Duration;

use firmware_protocol::message::{Action, Axis, Direction, HostMessage, McuMessage};

use super::{refused, shutdown, Rig};
use crate::clock::McuHz;
use crate::link::axes::{AxisStream, STEP_DT_S};
use crate::link::steps::{segments, step_times};
use crate::link::{LinkError, MotionLink};

/// How a homing ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Homed {
    /// Steps made, both ways.
    pub steps: u32,
    /// MCU clock of the end [ticks].
    pub clock: u64,
}

impl<L: MotionLink> Rig<L> {
    /// Homes `axis` toward `dir` at `speed_steps_per_s`, at most `max_steps`
    /// steps: the drivers come on, the MCU seeks the switch, steps off it and
    /// calls that position 0. An error if the switch was not found.
    pub async fn home(
        &mut self,
        axis: Axis,
        dir: Direction,
        speed_steps_per_s: f64,
        max_steps: u32,
    ) -> Result<Homed, LinkError> {
        let hz = f64::from(self.info.clock_hz);
        let interval = (hz / speed_steps_per_s.max(1e-3)).round().min(f64::from(u32::MAX)) as u32;
        self.hold().await?;
        self.link
            .send(HostMessage::Schedule {
                clock: 0,
                action: Action::EnableDrivers { on: true },
            })
            .await?;
        self.link
            .send(HostMessage::Home {
                axis,
                dir,
                interval,
                max_steps,
            })
            .await?;
        // Both ways at most, and a second to spare [MCU ticks].
        let budget = (f64::from(max_steps) + 2.0) * f64::from(interval) + hz;
        let until = self.mcu_now() + budget;
        let m = self
            .wait_mcu(until, |m| matches!(m, McuMessage::Homed { axis: a, .. } if *a == axis))
            .await?
            .ok_or(LinkError::Timeout("the end of the homing"))?;
        match m {
            McuMessage::Homed {
                found: true,
                steps,
                clock,
                ..
            } => Ok(Homed { steps, clock }),
            _ => Err(LinkError::Fault(format!(
                "{axis:?}: no home switch within {max_steps} steps: check the switch and its wiring"
            ))),
        }
    }

    /// Moves idle `axis` by `steps` (sign: direction) along a trapezoid of
    /// `speed_steps_per_s` and `accel_steps_per_s2`, and waits until it is done.
    pub async fn move_axis(
        &mut self,
        axis: Axis,
        steps: i64,
        speed_steps_per_s: f64,
        accel_steps_per_s2: f64,
    ) -> Result<(), LinkError> {
        if steps == 0 {
            return Ok(());
        }
        let hz = f64::from(self.info.clock_hz);
        let (d, v, a) = (steps.unsigned_abs() as f64, speed_steps_per_s, accel_steps_per_s2);
        // Triangle when the distance is too short to reach the speed.
        let v = v.min((a * d).sqrt());
        let ta = v / a;
        let total = 2.0 * ta + (d - v * ta) / v;
        let sign = steps.signum() as f64;
        let n = move |t: f64| {
            let t = t.clamp(0.0, total);
            let x = if t < ta {
                0.5 * a * t * t
            } else if t <= total - ta {
                0.5 * a * ta * ta + v * (t - ta)
            } else {
                d - 0.5 * a * (total - t) * (total - t)
            };
            sign * x
        };
        self.hold().await?;
        let mcu = McuHz(hz);
        let start = (self.mcu_now() + mcu.ticks_f(0.05)).round() as u64;
        let plan = segments(&step_times(n, total, STEP_DT_S), start, hz);
        let mut stream = AxisStream::new(axis, &plan, self.info.axes[axis].queue_capacity);
        self.link
            .send(HostMessage::ResetStepClock { axis, clock: start })
            .await?;
        let end = plan.ideal.last().map_or(start, |s| s.0) as f64;
        while !stream.done() {
            for msg in stream.due(self.mcu_now(), mcu.ticks_f(0.5), mcu.ticks_f(0.02)) {
                self.link.send(msg).await?;
            }
            self.wait_mcu(self.mcu_now() + mcu.ticks_f(0.02), |_| false).await?;
        }
        self.wait_mcu(end + mcu.ticks_f(0.02), |_| false).await?;
        Ok(())
    }

    /// Lockstep: waits until the simulated MCU is at its horizon (what is sent
    /// then reaches it at that clock). Otherwise nothing.
    async fn hold(&mut self) -> Result<(), LinkError> {
        if !self.pacer.hold().await {
            return Err(LinkError::Timeout("the simulated MCU to reach the lockstep horizon"));
        }
        Ok(())
    }

    /// Reads messages until one matches `want` (returned) or the MCU clock
    /// passes `until` (`None`). A shutdown or a refusal is an error.
    async fn wait_mcu(
        &mut self,
        until: f64,
        want: impl Fn(&McuMessage) -> bool,
    ) -> Result<Option<McuMessage>, LinkError> {
        loop {
            self.pacer.let_run();
            if let Ok(r) = tokio::time::timeout(Duration::from_millis(5), self.link.recv()).await {
                match r?.0 {
                    m if want(&m) => return Ok(Some(m)),
                    McuMessage::Shutdown { reason, clock } => return Err(shutdown(reason, clock)),
                    McuMessage::Refused { seq, command, reason } => return Err(refused(seq, command, reason)),
                    _ => {}
                }
            }
            if self.mcu_now() > until {
                return Ok(None);
            }
        }
    }
}
