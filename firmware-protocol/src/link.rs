//! Reliable, ordered delivery over frames (both ends run the same machine).
//!
//! Sender: data frames get consecutive sequence numbers; at most
//! `min(W, peer window)` are unacknowledged; when the oldest has waited one
//! RTO, every unacknowledged frame is sent again in order (go-back-N) and the
//! RTO doubles. RTT samples come only from frames sent once (Karn).
//! Receiver: a data frame is delivered only if its `seq` is the next expected
//! one; duplicates and frames after a gap are dropped. Every data frame
//! received schedules an acknowledgement, piggybacked on the next data frame
//! or sent as a pure ack (`len = 0`).
//!
//! A link that went `max_retries` expiries without progress is *dead*
//! ([`Link::dead`]); it still acknowledges its peer and keeps retransmitting
//! at the largest RTO: what a dead link means is the owner's decision (the
//! MCU shuts down, the host aborts the run). Link-reset frames are not the
//! link's business either: [`Link::receive`] returns [`Received::Reset`] for
//! them and the owner calls [`Link::reset`] when the spec says so.

use crate::frame::{encode, Frame};
use crate::{RtoEstimator, MAX_FRAME, MAX_PAYLOAD};

/// What a received frame meant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Received<'a> {
    /// New data, in order: deliver it.
    Data(&'a [u8]),
    /// A pure acknowledgement.
    AckOnly,
    /// A frame already delivered (its ack was lost): dropped, re-acked.
    Duplicate,
    /// A frame after a gap (an earlier one was lost): dropped, re-acked.
    OutOfOrder,
    /// A link-reset frame `(seq, ack)`: not processed, the owner decides.
    Reset(u8, u8),
}

/// A data frame cannot be sent now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkError {
    /// The send window is full (or the payload too long): wait for acknowledgements.
    WindowFull,
}

/// Counters for diagnostics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// New data frames sent.
    pub sent: u32,
    /// Data frames sent again.
    pub retransmitted: u32,
    /// Data frames delivered.
    pub delivered: u32,
    /// Duplicates dropped.
    pub duplicates: u32,
    /// Frames after a gap dropped.
    pub out_of_order: u32,
}

#[derive(Debug, Clone)]
struct Pending {
    seq: u8,
    payload: heapless::Vec<u8, MAX_PAYLOAD>,
    sent_us: u64,
    retransmitted: bool,
}

/// One end of the link, with room for `W` unacknowledged frames (W < 128).
#[derive(Debug, Clone)]
pub struct Link<const W: usize> {
    next_seq: u8,
    unacked: heapless::Deque<Pending, W>,
    peer_window: usize,
    expected: u8,
    ack_due: bool,
    rto: RtoEstimator,
    timer_start_us: Option<u64>,
    resend_cursor: Option<usize>,
    retries: u8,
    max_retries: u8,
    dup_acks: u8,
    /// A fast retransmission was made and no new data has been acknowledged
    /// since: duplicate acks start no other (spec section 3, Fast retransmit).
    recovering: bool,
    stats: LinkStats,
}

impl<const W: usize> Default for Link<W> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const W: usize> Link<W> {
    /// A fresh link: sequence numbers start at 0, window W, 8 retries,
    /// RTO per [`RtoEstimator::DEFAULT`].
    pub const fn new() -> Self {
        Self {
            next_seq: 0,
            unacked: heapless::Deque::new(),
            peer_window: W,
            expected: 0,
            ack_due: false,
            rto: RtoEstimator::DEFAULT,
            timer_start_us: None,
            resend_cursor: None,
            retries: 0,
            max_retries: 8,
            dup_acks: 0,
            recovering: false,
            stats: LinkStats {
                sent: 0,
                retransmitted: 0,
                delivered: 0,
                duplicates: 0,
                out_of_order: 0,
            },
        }
    }

    /// A fresh link with its own retransmission timer bounds.
    pub const fn with_rto(rto: RtoEstimator) -> Self {
        let mut link = Self::new();
        link.rto = rto;
        link
    }

    /// Back to the state of a fresh link (sequence numbers 0, nothing in
    /// flight, initial RTO), keeping the window, RTO bounds and counters.
    pub fn reset(&mut self) {
        let (peer_window, stats, bounds) = (self.peer_window, self.stats, self.rto.fresh());
        *self = Self::with_rto(bounds);
        self.peer_window = peer_window;
        self.stats = stats;
    }

    /// The oldest frame went unacknowledged through `max_retries` expiries
    /// in a row: the peer is gone or not listening.
    pub fn dead(&self) -> bool {
        self.retries >= self.max_retries
    }

    /// Expiries in a row without progress.
    pub fn retries(&self) -> u8 {
        self.retries
    }

    /// The next `seq` expected from the peer.
    pub fn expected(&self) -> u8 {
        self.expected
    }

    /// The `seq` the next data frame will carry.
    pub fn next_seq(&self) -> u8 {
        self.next_seq
    }

    /// A pure acknowledgement frame (`len = 0`) into `out`: it consumes no
    /// sequence number and no window, so it can keep the peer's watchdog fed
    /// while the window is full.
    pub fn keepalive(&mut self, out: &mut [u8; MAX_FRAME]) -> usize {
        self.ack_due = false;
        encode(self.next_seq, self.expected, &[], out)
    }

    /// Limits the window to what the peer can buffer (from the handshake).
    pub fn set_peer_window(&mut self, frames: u8) {
        self.peer_window = usize::from(frames).clamp(1, W);
    }

    /// Data frames sent and not yet acknowledged.
    pub fn in_flight(&self) -> usize {
        self.unacked.len()
    }

    /// A new data frame may be sent now.
    pub fn can_send(&self) -> bool {
        self.unacked.len() < self.peer_window
    }

    /// Counters.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// The retransmission timer.
    pub fn rto(&self) -> &RtoEstimator {
        &self.rto
    }

    /// Sends `payload` (1..=MAX_PAYLOAD bytes) as a new data frame into `out`;
    /// returns the frame length.
    pub fn send(&mut self, payload: &[u8], now_us: u64, out: &mut [u8; MAX_FRAME]) -> Result<usize, LinkError> {
        if !self.can_send() {
            return Err(LinkError::WindowFull);
        }
        let payload = heapless::Vec::from_slice(payload).map_err(|_| LinkError::WindowFull)?;
        let n = encode(self.next_seq, self.expected, &payload, out);
        let pending = Pending {
            seq: self.next_seq,
            payload,
            sent_us: now_us,
            retransmitted: false,
        };
        if self.unacked.push_back(pending).is_err() {
            return Err(LinkError::WindowFull);
        }
        self.next_seq = self.next_seq.wrapping_add(1);
        self.timer_start_us.get_or_insert(now_us);
        self.ack_due = false;
        self.stats.sent += 1;
        Ok(n)
    }

    /// Processes an intact frame from the peer.
    pub fn receive<'a>(&mut self, frame: &'a Frame, now_us: u64) -> Received<'a> {
        if frame.reset {
            return Received::Reset(frame.seq, frame.ack);
        }
        self.take_ack(frame.ack, now_us, frame.payload.is_empty());
        if frame.payload.is_empty() {
            return Received::AckOnly;
        }
        self.ack_due = true;
        let ahead = frame.seq.wrapping_sub(self.expected) as i8;
        match ahead {
            0 => {
                self.expected = self.expected.wrapping_add(1);
                self.stats.delivered += 1;
                Received::Data(&frame.payload)
            }
            d if d < 0 => {
                self.stats.duplicates += 1;
                Received::Duplicate
            }
            _ => {
                self.stats.out_of_order += 1;
                Received::OutOfOrder
            }
        }
    }

    /// Call often: writes the next frame that must go out (a retransmission
    /// or a pure ack) into `out` and returns its length, or `None`. Acks go
    /// out even when the link is [dead](Link::dead).
    pub fn poll(&mut self, now_us: u64, out: &mut [u8; MAX_FRAME]) -> Option<usize> {
        if let Some(start) = self.timer_start_us {
            if self.resend_cursor.is_none() && now_us >= start + u64::from(self.rto.rto_us()) {
                self.retries = self.retries.saturating_add(1);
                self.rto.backoff();
                // The batch this expiry sends may lose its first frame too: its
                // duplicate acks may start one fast retransmission (one per
                // expiry: no storm), rather than leaving the repair to a doubled RTO.
                self.recovering = false;
                self.dup_acks = 0;
                self.resend_cursor = Some(0);
                self.timer_start_us = Some(now_us);
            }
        }
        if let Some(i) = self.resend_cursor {
            if let Some(p) = self.unacked.iter_mut().nth(i) {
                p.retransmitted = true;
                p.sent_us = now_us;
                let n = encode(p.seq, self.expected, &p.payload, out);
                self.stats.retransmitted += 1;
                self.ack_due = false;
                // `recovering` stays set until new data is acknowledged: the peer
                // acknowledges every duplicate of this batch, and those acks must
                // not start another one (a storm of batches on a slow or lossy
                // link: the QEMU lock-up of issue 21). The RTO remains the backstop.
                self.resend_cursor = if i + 1 < self.unacked.len() { Some(i + 1) } else { None };
                return Some(n);
            }
            self.resend_cursor = None;
        }
        if self.ack_due {
            self.ack_due = false;
            return Some(encode(self.next_seq, self.expected, &[], out));
        }
        None
    }

    /// When [`Link::poll`] next has something to do on its own (a
    /// retransmission), as `now_us` of the peer's clock; `None`: only on input.
    pub fn next_timeout_us(&self) -> Option<u64> {
        self.timer_start_us.map(|s| s + u64::from(self.rto.rto_us()))
    }

    fn take_ack(&mut self, ack: u8, now_us: u64, pure_ack: bool) {
        let mut progressed = false;
        while let Some(front) = self.unacked.front() {
            let distance = usize::from(ack.wrapping_sub(front.seq));
            if distance == 0 || distance > self.unacked.len() {
                break;
            }
            if !front.retransmitted {
                let rtt = now_us.saturating_sub(front.sent_us).min(u64::from(u32::MAX)) as u32;
                self.rto.sample(rtt);
            }
            self.unacked.pop_front();
            self.resend_cursor = self.resend_cursor.map(|c| c.saturating_sub(1));
            progressed = true;
        }
        if pure_ack && !progressed && !self.unacked.is_empty() && !self.recovering {
            // The peer acks every frame it drops: two pure acks that do not
            // move mean a frame was lost. Resend now instead of waiting for the RTO.
            self.dup_acks = self.dup_acks.saturating_add(1);
            if self.dup_acks >= 2 && self.resend_cursor.is_none() {
                self.resend_cursor = Some(0);
                self.recovering = true;
                self.dup_acks = 0;
            }
        }
        if progressed {
            self.rto.progress();
            self.retries = 0;
            self.dup_acks = 0;
            self.recovering = false;
            self.timer_start_us = if self.unacked.is_empty() { None } else { Some(now_us) };
            if self.resend_cursor.is_some_and(|c| c >= self.unacked.len()) {
                self.resend_cursor = None;
            }
        }
    }
}
