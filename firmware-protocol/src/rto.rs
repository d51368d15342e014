//! Retransmission timeout per RFC 6298, in microseconds.

/// Smoothed RTT estimator and retransmission timeout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtoEstimator {
    srtt_us: Option<u32>,
    rttvar_us: u32,
    rto_us: u32,
    /// The timeout before any backoff: SRTT + 4 RTTVAR clamped (or the initial one).
    base_us: u32,
    initial_us: u32,
    min_us: u32,
    max_us: u32,
}

/// Clock granularity G of RFC 6298 [us].
const GRANULARITY_US: u32 = 1_000;

impl RtoEstimator {
    /// Initial RTO 100 ms, clamped to [10 ms, 200 ms]. The minimum is below
    /// Klipper's 25 ms: on a serial link with a few ms of RTT and a fifth of
    /// the frames corrupted, every loss the acks cannot reveal costs one
    /// minimum RTO, and 25 ms left the link short of a stream's 100 frames/s
    /// (`tests/link.rs`, paced stream). The maximum keeps a retransmission
    /// within the MCU's 250 ms watchdog. Both ends use these bounds (spec section 3).
    pub const DEFAULT: Self = Self::new(100_000, 10_000, 200_000);

    /// An estimator with no samples yet.
    pub const fn new(initial_us: u32, min_us: u32, max_us: u32) -> Self {
        Self {
            srtt_us: None,
            rttvar_us: 0,
            rto_us: initial_us,
            base_us: initial_us,
            initial_us,
            min_us,
            max_us,
        }
    }

    /// The same bounds, with no samples and the initial timeout.
    pub const fn fresh(&self) -> Self {
        Self::new(self.initial_us, self.min_us, self.max_us)
    }

    /// Takes one RTT measurement (never from a retransmitted frame: Karn's rule).
    pub fn sample(&mut self, rtt_us: u32) {
        let (srtt, rttvar) = match self.srtt_us {
            None => (rtt_us, rtt_us / 2),
            Some(srtt) => {
                let rttvar = (3 * u64::from(self.rttvar_us) + u64::from(srtt.abs_diff(rtt_us))) / 4;
                let srtt = (7 * u64::from(srtt) + u64::from(rtt_us)) / 8;
                (srtt as u32, rttvar as u32)
            }
        };
        self.srtt_us = Some(srtt);
        self.rttvar_us = rttvar;
        let rto = u64::from(srtt) + u64::from(GRANULARITY_US.max(rttvar.saturating_mul(4)));
        self.rto_us = rto.clamp(u64::from(self.min_us), u64::from(self.max_us)) as u32;
        self.base_us = self.rto_us;
    }

    /// New data was acknowledged: the peer is receiving again, so the
    /// backoff is undone (spec section 3, RTO). Karn's rule allows no sample
    /// from a retransmitted frame, and under heavy loss nearly every frame in
    /// flight is one: without this a single double loss kept the timeout at
    /// its 200 ms maximum for seconds, and every later loss cost that long.
    pub fn progress(&mut self) {
        self.rto_us = self.base_us;
    }

    /// Doubles the timeout after an expiry (RFC 6298 5.5), up to the maximum.
    pub fn backoff(&mut self) {
        self.rto_us = self.rto_us.saturating_mul(2).min(self.max_us);
    }

    /// The current timeout [us].
    pub fn rto_us(&self) -> u32 {
        self.rto_us
    }

    /// The smoothed RTT, once measured [us].
    pub fn srtt_us(&self) -> Option<u32> {
        self.srtt_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_rfc_6298() {
        let mut e = RtoEstimator::DEFAULT;
        assert_eq!(e.rto_us(), 100_000);
        e.sample(10_000);
        // SRTT = R, RTTVAR = R/2, RTO = SRTT + 4 RTTVAR = 30 ms.
        assert_eq!((e.srtt_us(), e.rto_us()), (Some(10_000), 30_000));
        e.sample(2_000);
        // RTTVAR = 3/4 5000 + 1/4 8000 = 5750; SRTT = 7/8 10000 + 1/8 2000 = 9000; RTO = 9000 + 23000.
        assert_eq!((e.srtt_us(), e.rto_us()), (Some(9_000), 32_000));
        for _ in 0..50 {
            e.sample(100);
        }
        assert_eq!(e.rto_us(), 10_000, "clamped to the minimum");
        e.backoff();
        assert_eq!(e.rto_us(), 20_000);
        for _ in 0..10 {
            e.backoff();
        }
        assert_eq!(e.rto_us(), 200_000, "clamped to the spec's maximum");
        e.progress();
        assert_eq!(e.rto_us(), 10_000, "new data acknowledged: the backoff is undone");
    }
}
