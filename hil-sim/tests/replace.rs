//! A closed-loop re-plan through the stream, against the simulated firmware
//! over its pty: the reel follows the new profile from the cut on, and a
//! re-plan whose cut has passed is refused by the MCU and leaves the plan running.

use firmware_core::FirmwareConfig;
use hil_sim::runtime::{Faults, Record, Sim};
use tetherlab::link::serial::SerialLink;
use tetherlab::link::session::{Replacement, Rig, StreamConfig, StreamEnd, StreamEvent, StreamReport};
use tetherlab::plan::Spliced;
use tetherlab::profile::{Profile, SampledProfile};

const HZ: f64 = 1e6;
const SPM: f64 = 40_000.0;

/// Hermite cubic from (l0, v0) to (l1, 0) over `tf_s`.
fn cubic(l0: f64, v0: f64, l1: f64, tf_s: f64) -> SampledProfile {
    let t: Vec<f64> = (0..=80).map(|i| tf_s * f64::from(i) / 80.0).collect();
    let (a, b) = (
        3.0 * (l1 - l0) / (tf_s * tf_s) - 2.0 * v0 / tf_s,
        -2.0 * (l1 - l0) / (tf_s * tf_s * tf_s) + v0 / (tf_s * tf_s),
    );
    let l = t.iter().map(|&t| l0 + v0 * t + a * t * t + b * t * t * t).collect();
    let v = t.iter().map(|&t| v0 + 2.0 * a * t + 3.0 * b * t * t).collect();
    let acc = t.iter().map(|&t| 2.0 * a + 6.0 * b * t).collect();
    SampledProfile::from_knots(t, l, Some(v), Some(acc))
}

/// A re-plan of `plan` from `cut_s` on: from its state there to rest at
/// 0.30 m (the plan stops at 0.36 m), by its tf.
fn rest_of(plan: &SampledProfile, cut_s: f64) -> SampledProfile {
    let at = plan.at(cut_s);
    cubic(at.l1_m, at.l1dot_mps, 0.30, plan.duration_s() - cut_s)
}

fn cfg() -> StreamConfig {
    StreamConfig {
        spin_up_s: 1.0,
        settle_s: 0.5,
        observe_s: 0.3,
        ..StreamConfig::default()
    }
}

/// Largest |executed - commanded| reel error [steps] over the transit.
fn reel_error(rec: &Record, report: &StreamReport, p: &dyn Profile) -> f64 {
    let l0 = p.at(0.0).l1_m;
    let mut worst: f64 = 0.0;
    let mut before = 0;
    for &(clock, pos) in &rec.steps[0] {
        let t = (clock as f64 - report.reel.start_clock as f64) / HZ;
        let c = (p.at(t.clamp(0.0, p.duration_s())).l1_m - l0) * SPM;
        worst = worst.max((f64::from(before) - c).abs()).max((f64::from(pos) - c).abs());
        before = pos;
    }
    worst
}

/// Streams `plan`, handing over a re-plan from `cut_s` on once telemetry
/// reaches `send_at_s` (run time); returns the record, the report and the MCU's answer.
async fn stream_with_replacement(
    plan: &SampledProfile,
    rest: SampledProfile,
    cut_s: f64,
    send_at_s: f64,
) -> (Record, StreamReport, bool, Vec<String>) {
    let (rec, report, end, took, seen) = stream_and_maybe_stop(plan, rest, cut_s, send_at_s, false).await;
    assert_eq!(end, StreamEnd::Completed);
    (rec, report, took, seen)
}

/// As [`stream_with_replacement`]; with `stop`, the operator stops the run
/// (Ctrl-C) right after the re-plan is handed over.
async fn stream_and_maybe_stop(
    plan: &SampledProfile,
    rest: SampledProfile,
    cut_s: f64,
    send_at_s: f64,
    stop_too: bool,
) -> (Record, StreamReport, StreamEnd, bool, Vec<String>) {
    let sim = Sim::start(FirmwareConfig::paper_rig(), Faults::default()).expect("pty");
    let link = SerialLink::open(&sim.device).expect("open");
    let mut rig = Rig::connect(link).await.expect("handshake");
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    rig.accept_replacements(rx);
    let (reply, answer) = std::sync::mpsc::channel();
    let mut pending = Some(Replacement {
        cut_s,
        profile: rest,
        reply,
    });
    let mut start_clock = None;
    let mut seen = Vec::new();
    let (stop_tx, stop) = tokio::sync::watch::channel(false);
    let (report, end, _) = rig
        .stream_with(plan, &cfg(), stop, &mut |e| match e {
            StreamEvent::Planned(r) => start_clock = Some(r.reel.start_clock),
            StreamEvent::Telemetry(t) => {
                let run_s = start_clock.map_or(f64::NEG_INFINITY, |c| (t.clock as f64 - c as f64) / HZ);
                if run_s >= send_at_s {
                    if let Some(r) = pending.take() {
                        tx.send(r).expect("the stream listens");
                        if stop_too {
                            let _ = stop_tx.send(true);
                        }
                    }
                }
            }
            StreamEvent::Replaced { .. } => seen.push("replaced".to_string()),
            StreamEvent::ReplaceRefused { .. } => seen.push("refused".to_string()),
            _ => {}
        })
        .await
        .expect("streams");
    let took = answer.recv().expect("an answer");
    (sim.stop(), report, end, took, seen)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_reel_follows_a_re_plan_from_its_cut() {
    let plan = cubic(0.04, 0.0, 0.36, 2.0);
    let cut = 1.2;
    let rest = rest_of(&plan, cut);
    let (rec, report, took, seen) = stream_with_replacement(&plan, rest.clone(), cut, 0.5).await;
    assert!(took, "the MCU took the re-plan: {seen:?}");
    assert_eq!(seen, ["replaced"]);
    assert!(rec.shutdowns.is_empty(), "{:?}", rec.shutdowns);
    let spliced = Spliced {
        before: &plan,
        after: &rest,
        t0_s: cut,
    };
    let worst = reel_error(&rec, &report, &spliced);
    let final_pos = rec.steps[0].last().map(|s| s.1).expect("moved");
    eprintln!("re-plan at {cut} s: executed within {worst:.2} steps of plan-then-re-plan, final position {final_pos}");
    assert!(worst <= 1.5, "{worst} steps off the spliced profile");
    assert_eq!(final_pos, ((0.30 - 0.04) * SPM).round() as i32);
    assert!(
        reel_error(&rec, &report, &plan) > 1000.0,
        "it did not follow the old plan"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_re_plan_too_close_to_its_cut_is_not_sent_and_the_plan_runs_on() {
    let plan = cubic(0.04, 0.0, 0.36, 2.0);
    // Sent at 0.8 s of the transit for a cut at 0.2 s (passed), and for one
    // at 0.85 s (under MIN_CUT_AHEAD_S ahead: the kept steps would run out
    // before the new ones arrived).
    for cut in [0.2, 0.85] {
        let rest = rest_of(&plan, cut);
        let (rec, report, took, seen) = stream_with_replacement(&plan, rest, cut, 0.8).await;
        assert!(!took);
        assert!(seen.is_empty(), "{seen:?}");
        assert!(rec.shutdowns.is_empty(), "{:?}", rec.shutdowns);
        let worst = reel_error(&rec, &report, &plan);
        assert!(worst <= 1.0, "{worst} steps off the plan");
        assert_eq!(rec.steps[0].last().map(|s| s.1), Some(12_800));
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_with_a_re_plan_in_flight_leaves_the_reel_halted() {
    let plan = cubic(0.04, 0.0, 0.36, 2.0);
    let cut = 1.2;
    let rest = rest_of(&plan, cut);
    let (rec, _, end, took, seen) = stream_and_maybe_stop(&plan, rest, cut, 0.5, true).await;
    assert_eq!(end, StreamEnd::Stopped);
    assert!(!took, "a re-plan must not restart a stopped reel: {seen:?}");
    assert!(rec.shutdowns.is_empty(), "a controlled stop: {:?}", rec.shutdowns);
    // The reel halted near where it was at 0.5 s of the transit, far short of either end.
    let final_pos = rec.steps[0].last().map_or(0, |s| s.1);
    let at_stop = ((plan.at(0.6).l1_m - 0.04) * SPM) as i32;
    assert!(
        final_pos < at_stop,
        "the reel moved on to {final_pos} steps (at 0.6 s: {at_stop})"
    );
}
