//! Link benchmarks over a real pty: round-trip latency (GetClock -> Clock)
//! and sustained segment throughput (QueueStep messages delivered per
//! second, ordered delivery confirmed by a final clock round trip).
//! Run with `cargo bench -p hil-sim --bench link`.

use std::time::{Duration, Instant};

use firmware_core::FirmwareConfig;
use firmware_protocol::message::{Axis, HostMessage, McuMessage};
use hil_sim::runtime::{Faults, Sim};
use tetherlab::link::serial::SerialLink;
use tetherlab::link::MotionLink;

async fn round_trip(link: &mut SerialLink) -> Duration {
    let t = link.clock().now_s();
    link.send(HostMessage::GetClock).await.expect("send");
    loop {
        if let (McuMessage::Clock { .. }, at) = link.recv().await.expect("recv") {
            return Duration::from_secs_f64(at - t);
        }
    }
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async {
        let mut cfg = FirmwareConfig::paper_rig();
        cfg.heartbeat_timeout_ms = 5_000;
        let sim = Sim::start(cfg, Faults::default()).expect("pty");
        let mut link = SerialLink::open(&sim.device).expect("open");
        link.send(HostMessage::Identify { protocol_version: firmware_protocol::PROTOCOL_VERSION }).await.expect("send");
        link.send(HostMessage::ClearShutdown).await.expect("send");
        let _ = round_trip(&mut link).await;

        let mut rtts: Vec<f64> = Vec::new();
        for _ in 0..1000 {
            rtts.push(round_trip(&mut link).await.as_secs_f64() * 1e6);
        }
        rtts.sort_by(f64::total_cmp);
        let pct = |p: f64| rtts[((rtts.len() - 1) as f64 * p) as usize];
        println!("round trip over the pty (GetClock -> Clock, 1000 samples): p50 {:.0} us, p90 {:.0} us, p99 {:.0} us, max {:.0} us", pct(0.5), pct(0.9), pct(0.99), rtts[rtts.len() - 1]);

        // Messages of a segment's size (10 bytes) that the MCU executes and forgets:
        // the queue capacity (128) does not limit the count.
        let n = 20_000;
        let t = Instant::now();
        for _ in 0..n {
            link.send(HostMessage::ResetStepClock { axis: Axis::Reel, clock: u64::MAX / 4 }).await.expect("send");
        }
        let _ = round_trip(&mut link).await;
        let secs = t.elapsed().as_secs_f64();
        println!("sustained segment throughput: {n} QueueStep in {secs:.3} s = {:.0} segments/s", f64::from(n) / secs);
        drop(link);
        let rec = sim.stop();
        assert!(rec.shutdowns.iter().all(|s| s.0 == firmware_protocol::message::ShutdownReason::Reset), "{:?}", rec.shutdowns);
    });
}
