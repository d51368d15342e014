//! The link layer over a lossy, corrupting, delaying channel with a virtual
//! clock: everything arrives exactly once and in order, in both directions.

use std::collections::VecDeque;

use firmware_protocol::frame::Decoder;
use firmware_protocol::link::{Link, LinkError, Received};
use firmware_protocol::MAX_FRAME;
use proptest::prelude::*;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// One direction of the wire: frames in flight with their arrival time.
struct Wire {
    in_flight: VecDeque<(u64, Vec<u8>)>,
    latency_us: u64,
    drop: f64,
    corrupt_byte: f64,
}

impl Wire {
    fn send(&mut self, now: u64, bytes: &[u8], rng: &mut Rng) {
        if rng.next() < self.drop {
            return;
        }
        let mut b = bytes.to_vec();
        for x in b.iter_mut() {
            if rng.next() < self.corrupt_byte {
                *x ^= 1 << (rng.next() * 8.0) as u32;
            }
        }
        let jitter = (rng.next() * 500.0) as u64;
        let at = (now + self.latency_us + jitter).max(self.in_flight.back().map_or(0, |f| f.0));
        self.in_flight.push_back((at, b));
    }

    fn arrived(&mut self, now: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        while self.in_flight.front().is_some_and(|f| f.0 <= now) {
            out.push(self.in_flight.pop_front().expect("front").1);
        }
        out
    }
}

struct End {
    link: Link<8>,
    decoder: Decoder,
    got: Vec<u32>,
    to_send: VecDeque<u32>,
}

impl End {
    fn new(n: u32, offset: u32) -> Self {
        Self {
            link: Link::new(),
            decoder: Decoder::new(),
            got: Vec::new(),
            to_send: (offset..offset + n).collect(),
        }
    }

    fn step(&mut self, now: u64, incoming: Vec<Vec<u8>>, out: &mut Wire, rng: &mut Rng) -> Result<(), LinkError> {
        for bytes in incoming {
            for b in bytes {
                if let Some(Ok(frame)) = self.decoder.push(b) {
                    if let Received::Data(p) = self.link.receive(&frame, now) {
                        self.got.push(u32::from_le_bytes(p.try_into().expect("4 bytes")));
                    }
                }
            }
        }
        let mut buf = [0u8; MAX_FRAME];
        while self.link.can_send() {
            let Some(v) = self.to_send.pop_front() else { break };
            let n = self.link.send(&v.to_le_bytes(), now, &mut buf)?;
            out.send(now, &buf[..n], rng);
        }
        while let Some(n) = self.link.poll(now, &mut buf) {
            out.send(now, &buf[..n], rng);
        }
        Ok(())
    }
}

/// Runs both ends until everything is delivered; returns the virtual time taken [us].
fn run(n: u32, drop: f64, corrupt_byte: f64, seed: u64) -> (End, End, u64) {
    let mut rng = Rng(seed.max(1));
    let mut a = End::new(n, 0);
    let mut b = End::new(n, 1_000_000);
    let mut ab = Wire {
        in_flight: VecDeque::new(),
        latency_us: 2_000,
        drop,
        corrupt_byte,
    };
    let mut ba = Wire {
        in_flight: VecDeque::new(),
        latency_us: 2_000,
        drop,
        corrupt_byte,
    };
    let mut now = 0;
    while (a.got.len() < n as usize || b.got.len() < n as usize || a.link.in_flight() + b.link.in_flight() > 0)
        && now < 600_000_000
    {
        let to_a = ba.arrived(now);
        a.step(now, to_a, &mut ab, &mut rng).expect("link alive");
        let to_b = ab.arrived(now);
        b.step(now, to_b, &mut ba, &mut rng).expect("link alive");
        now += 250;
    }
    (a, b, now)
}

#[test]
fn clean_link_delivers_in_order_without_retransmissions() {
    let (a, b, _) = run(2000, 0.0, 0.0, 7);
    assert_eq!(b.got, (0..2000).collect::<Vec<_>>());
    assert_eq!(a.got, (1_000_000..1_002_000).collect::<Vec<_>>());
    assert_eq!(a.link.stats().retransmitted, 0);
    assert!(a.link.rto().srtt_us().is_some_and(|s| s >= 2_000), "RTT measured");
}

#[test]
fn lossy_link_delivers_everything_exactly_once_in_order() {
    // 1 % of frames dropped and 1 % of bytes corrupted, both directions.
    let (a, b, _) = run(3000, 0.01, 0.01, 12345);
    assert_eq!(b.got, (0..3000).collect::<Vec<_>>(), "nothing lost, nothing duplicated");
    assert_eq!(a.got, (1_000_000..1_003_000).collect::<Vec<_>>());
    let s = a.link.stats();
    assert!(s.retransmitted > 0, "losses were repaired by retransmission: {s:?}");
    assert!(
        b.link.stats().duplicates + b.link.stats().out_of_order > 0,
        "duplicates and gaps were suppressed"
    );
}

#[test]
fn window_is_bounded_by_the_peer() {
    let mut link: Link<8> = Link::new();
    link.set_peer_window(3);
    let mut buf = [0u8; MAX_FRAME];
    for i in 0..3u8 {
        assert!(link.send(&[i], 0, &mut buf).is_ok());
    }
    assert_eq!(link.send(&[9], 0, &mut buf), Err(LinkError::WindowFull));
    assert_eq!(link.in_flight(), 3);
}

#[test]
fn silent_peer_is_declared_dead_after_the_retries_and_is_still_acknowledged() {
    let mut link: Link<8> = Link::new();
    let mut peer: Link<8> = Link::new();
    let mut buf = [0u8; MAX_FRAME];
    link.send(&[1], 0, &mut buf).expect("sent");
    let mut now = 0;
    let mut resent = Vec::new();
    while !link.dead() {
        now += 1_000;
        if link.poll(now, &mut buf).is_some() {
            resent.push(now);
        }
        assert!(now < 20_000_000, "must give up");
    }
    // Backoff per the spec: 100 ms doubled up to 200 ms: 0.2 + 0.2 + ... seconds.
    assert_eq!(resent.len(), 8, "dead at the 8th expiry, which still retransmits");
    let gaps: Vec<u64> = resent.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(resent[0], 100_000);
    assert!(gaps.iter().all(|&g| g == 200_000), "capped at 200 ms: {gaps:?}");
    // Dead, but the peer's data is still acknowledged.
    let n = peer.send(&[7], now, &mut buf).expect("peer sends");
    let mut d = Decoder::new();
    let frame = buf[..n]
        .iter()
        .find_map(|&b| d.push(b))
        .expect("frame")
        .expect("intact");
    assert_eq!(link.receive(&frame, now), Received::Data(&[7]));
    let n = link
        .poll(now, &mut buf)
        .expect("an ack goes out though the link is dead");
    let ack = buf[..n]
        .iter()
        .find_map(|&b| d.push(b))
        .expect("frame")
        .expect("intact");
    assert_eq!((ack.ack, ack.payload.len()), (1, 0));
    // It keeps retransmitting at the largest RTO, for a peer that comes back.
    assert!(link.poll(now + 200_000, &mut buf).is_some());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn any_loss_pattern_is_repaired(seed in 1u64..u64::MAX, drop in 0.0f64..0.2, corrupt in 0.0f64..0.02) {
        let (a, b, _) = run(300, drop, corrupt, seed);
        prop_assert_eq!(b.got, (0..300).collect::<Vec<_>>());
        prop_assert_eq!(a.got, (1_000_000..1_000_300).collect::<Vec<_>>());
    }
}

/// One end of a paced stream: a 12-byte message (a `QueueStep`'s size) offered
/// every `every_us`, its index in the first 4 bytes.
struct Paced {
    link: Link<16>,
    decoder: Decoder,
    every_us: u64,
    offered: u32,
    backlog: VecDeque<u32>,
    got: Vec<(u32, u64)>,
}

impl Paced {
    fn new(every_us: u64) -> Self {
        Self {
            link: Link::new(),
            decoder: Decoder::new(),
            every_us,
            offered: 0,
            backlog: VecDeque::new(),
            got: Vec::new(),
        }
    }

    fn step(&mut self, now: u64, incoming: Vec<Vec<u8>>, out: &mut Wire, rng: &mut Rng) {
        for b in incoming.into_iter().flatten() {
            if let Some(Ok(frame)) = self.decoder.push(b) {
                if let Received::Data(p) = self.link.receive(&frame, now) {
                    self.got
                        .push((u32::from_le_bytes(p[..4].try_into().expect("4 bytes")), now));
                }
            }
        }
        while u64::from(self.offered) * self.every_us <= now {
            self.backlog.push_back(self.offered);
            self.offered += 1;
        }
        let mut buf = [0u8; MAX_FRAME];
        while self.link.can_send() {
            let Some(v) = self.backlog.pop_front() else { break };
            let mut payload = [0u8; 12];
            payload[..4].copy_from_slice(&v.to_le_bytes());
            let n = self.link.send(&payload, now, &mut buf).expect("window checked");
            out.send(now, &buf[..n], rng);
        }
        while let Some(n) = self.link.poll(now, &mut buf) {
            out.send(now, &buf[..n], rng);
        }
    }
}

/// The longest time from offering a message to its delivery [us], over
/// `run_us` of a host streaming 100 messages/s while the MCU answers with 50/s,
/// through 1 % frame loss and 1 % byte corruption each way.
fn worst_delivery_delay_us(seed: u64, run_us: u64) -> u64 {
    let mut rng = Rng(seed.max(1));
    let wire = || Wire {
        in_flight: VecDeque::new(),
        latency_us: 2_000,
        drop: 0.01,
        corrupt_byte: 0.01,
    };
    let (mut ab, mut ba) = (wire(), wire());
    let (mut host, mut mcu) = (Paced::new(10_000), Paced::new(20_000));
    let mut now = 0;
    while now < run_us {
        host.step(now, ba.arrived(now), &mut ab, &mut rng);
        mcu.step(now, ab.arrived(now), &mut ba, &mut rng);
        now += 250;
    }
    let got = &mcu.got;
    assert!(
        got.iter().enumerate().all(|(i, g)| g.0 == i as u32),
        "in order, exactly once"
    );
    got.iter()
        .map(|&(i, at)| at - u64::from(i) * 10_000)
        .max()
        .expect("delivered")
}

/// The host's 1 s lookahead must bridge every hold-up. Under the rules of
/// stop 27 (RTO at least 25 ms, its backoff kept until a sample from a frame
/// sent once, one fast retransmission per acknowledgement of new data) this
/// link carried about 40 of the 100 messages/s and fell 31-41 s behind in
/// every one of these 20 minutes; now the worst is under 200 ms.
#[test]
fn a_paced_stream_through_loss_is_never_held_up_for_long() {
    let worst: Vec<u64> = (1..=20).map(|seed| worst_delivery_delay_us(seed, 60_000_000)).collect();
    let max = *worst.iter().max().expect("seeds");
    eprintln!(
        "worst delivery delay per minute of stream [ms]: {:?}",
        worst.iter().map(|w| w / 1000).collect::<Vec<_>>()
    );
    assert!(max < 300_000, "a message waited {} ms", max / 1000);
}
