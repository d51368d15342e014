//! Streaming a transit, the async side: the [`StreamCore`] decides, this
//! driver sends its messages, feeds it what arrives and wakes it on the
//! pacer's tick.

use firmware_protocol::message::McuMessage;

use super::core::{Outbox, StreamCore, Tick};
use super::{Replacement, Replacements, Rig, StreamConfig, StreamEnd, StreamEvent, StreamReport, StreamStats};
use crate::link::pace::ClockReply;
use crate::link::{LinkError, MotionLink};
use crate::profile::Profile;

impl<L: MotionLink> Rig<L> {
    /// [`Rig::stream_with`] without events or a stop request.
    pub async fn stream(
        &mut self,
        profile: &(dyn Profile + Sync),
        cfg: &StreamConfig,
    ) -> Result<StreamReport, LinkError> {
        let (_keep, stop) = tokio::sync::watch::channel(false);
        self.stream_with(profile, cfg, stop, &mut |_| {}).await.map(|r| r.0)
    }

    /// Spins the table up, checks its rate, releases the clamp, runs the reel
    /// profile, observes, and spins down; the placed plan, every telemetry sample
    /// and clock fit goes to `on_event` (which must not block). Refuses
    /// (before any motion) a profile outside the limits. When `stop` turns
    /// true: the reel halts at once and the shaft ramps down behind its
    /// queued segments (a controlled stop, [`StreamEnd::Stopped`]).
    pub async fn stream_with(
        &mut self,
        profile: &(dyn Profile + Sync),
        cfg: &StreamConfig,
        stop: tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(StreamReport, StreamEnd, StreamStats), LinkError> {
        let plan = self.plan(profile, cfg, 0)?;
        self.stream_planned(plan, cfg, stop, on_event).await
    }

    /// As [`Rig::stream_with`], for a plan made (and checked) beforehand by
    /// [`Rig::plan`] with `start_clock` 0: it is placed on the MCU clock here.
    /// The work is the [`StreamCore`]'s; this moves its messages, wakes it
    /// and paces it.
    pub async fn stream_planned(
        &mut self,
        report: StreamReport,
        cfg: &StreamConfig,
        mut stop: tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(StreamReport, StreamEnd, StreamStats), LinkError> {
        // Whatever ends the stream (cancelled too) lets a lockstepped MCU run on.
        let _free_run = self.pacer.free_run();
        // Everything up to the first step is sent while a lockstepped MCU waits at the hold.
        if !self.pacer.hold().await {
            return Err(LinkError::Timeout("the simulated MCU to reach the lockstep horizon"));
        }
        // Planning takes a while for a long run, so the start is set only now.
        let (mut core, out) = StreamCore::start(report, cfg, self.info.axes, self.tick_now(false));
        self.drive(&mut core, out, &mut stop, on_event).await?;
        Ok(core.into_outcome())
    }

    /// Runs `core` to its end: sends what it asks, hands it every message,
    /// re-plan and wake-up, and closes the stream on the MCU.
    async fn drive(
        &mut self,
        core: &mut StreamCore,
        mut out: Outbox,
        stop: &mut tokio::sync::watch::Receiver<bool>,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(), LinkError> {
        let mut replacements = self.replacements.take();
        let mut finishing = false;
        loop {
            if !finishing && self.pacer.may_act() {
                let now = self.tick_now(*stop.borrow_and_update());
                let done = core.on_tick(now, &mut out);
                if self.flush_on_error(done, &mut out, on_event).await? {
                    StreamCore::finish(&mut out);
                    finishing = true;
                    if !self.pacer.finish() {
                        return self.flush(&mut out, on_event).await;
                    }
                }
                if let Some(msg) = self.pacer.after_act(self.clock.now_s()) {
                    out.send.push(msg);
                }
            }
            self.flush(&mut out, on_event).await?;
            tokio::select! {
                late_s = self.pacer.wake() => core.record_lateness(late_s),
                Some(r) = next_replacement(&mut replacements) => core.on_replacement(r, self.tick_now(false), &mut out),
                r = self.link.recv() => match r? {
                    (McuMessage::Clock { clock }, at) => match self.pacer.on_clock(clock, at) {
                        ClockReply::Finished => return Ok(()),
                        ClockReply::Synced(Some(fit)) => out.events.push(StreamEvent::ClockFit(fit)),
                        _ => {}
                    },
                    (msg, at) => {
                        let r = core.on_message(msg, at, &mut out);
                        self.flush_on_error(r, &mut out, on_event).await?;
                    }
                },
                _ = stop.changed() => {}
            }
        }
    }

    /// Sends what the core asked for and hands its events on, in order.
    async fn flush(
        &mut self,
        out: &mut Outbox,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<(), LinkError> {
        for e in out.events.drain(..) {
            on_event(e);
        }
        for msg in out.send.drain(..) {
            self.link.send(msg).await?;
        }
        Ok(())
    }

    /// `r`, having sent and handed on what the core produced on its way out
    /// when it is an error (a release cancelled, the late release's `ActionRan`).
    async fn flush_on_error<T>(
        &mut self,
        r: Result<T, LinkError>,
        out: &mut Outbox,
        on_event: &mut (dyn FnMut(StreamEvent) + Send),
    ) -> Result<T, LinkError> {
        if r.is_err() {
            let _ = self.flush(out, on_event).await;
        }
        r
    }

    /// Now, as the core sees it.
    fn tick_now(&self, stop_requested: bool) -> Tick {
        Tick {
            mcu: self.pacer.mcu_now(),
            host_s: self.clock.now_s(),
            fit: self.pacer.fit(),
            stop_requested,
        }
    }
}

/// The next re-plan, or never without a source.
async fn next_replacement(r: &mut Option<Replacements>) -> Option<Replacement> {
    match r {
        Some(rx) => rx.recv().await,
        None => std::future::pending().await,
    }
}
