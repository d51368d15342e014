//! The host link against the simulated firmware over a real pseudo-terminal,
//! through the serialport crate: clean and lossy runs, disconnect, reset, limits.

use firmware_core::FirmwareConfig;
use firmware_protocol::message::{Axis, ShutdownReason};
use hil_sim::runtime::{Faults, Record, Sim};
use tetherlab::link::serial::SerialLink;
use tetherlab::link::session::{Rig, StreamConfig, StreamReport};
use tetherlab::link::LinkError;
use tetherlab::profile::{Profile, SampledProfile};

const HZ: u32 = 1_000_000;
const REEL_STEPS_PER_M: f32 = 40_000.0;
const SHAFT_STEPS_PER_REV: f32 = 32_000.0;

/// The paper rig's emulated firmware with the reel limited to +-`reel_max` steps.
fn config(reel_max: i32) -> FirmwareConfig {
    let mut cfg = FirmwareConfig::paper_rig();
    cfg.axes[Axis::Reel].min_position = -reel_max;
    cfg.axes[Axis::Reel].max_position = reel_max;
    assert_eq!(
        (
            cfg.clock_hz,
            cfg.axes[Axis::Reel].steps_per_unit,
            cfg.axes[Axis::MainShaft].steps_per_unit
        ),
        (HZ, REEL_STEPS_PER_M, SHAFT_STEPS_PER_REV)
    );
    cfg
}

/// A rest-to-rest cubic descent of the paper's rig, 0.04 -> 0.36 m in `tf_s`.
fn profile(tf_s: f64) -> SampledProfile {
    let t: Vec<f64> = (0..=60).map(|i| tf_s * f64::from(i) / 60.0).collect();
    let l1 = t
        .iter()
        .map(|&t| {
            let s = t / tf_s;
            0.04 + 0.32 * (3.0 * s * s - 2.0 * s * s * s)
        })
        .collect();
    SampledProfile::from_knots(t, l1, None, None)
}

fn stream_config() -> StreamConfig {
    StreamConfig {
        spin_up_s: 1.0,
        settle_s: 0.5,
        observe_s: 0.5,
        ..StreamConfig::default()
    }
}

async fn run(sim: &Sim, p: &SampledProfile) -> Result<StreamReport, LinkError> {
    let link = SerialLink::open(&sim.device)?;
    let mut rig = Rig::connect(link).await?;
    rig.stream(p, &stream_config()).await
}

/// Largest |executed - commanded| reel error in steps, before and after every step.
fn reel_error(rec: &Record, report: &StreamReport, p: &SampledProfile) -> f64 {
    let l0 = p.at(0.0).l1_m;
    let commanded = |clock: u64| {
        let t = (clock as f64 - report.reel.start_clock as f64) / f64::from(HZ);
        (p.at(t.clamp(0.0, p.duration_s())).l1_m - l0) * f64::from(REEL_STEPS_PER_M)
    };
    let mut worst: f64 = 0.0;
    let mut before = 0;
    for &(clock, pos) in &rec.steps[0] {
        let c = commanded(clock);
        worst = worst.max((f64::from(before) - c).abs()).max((f64::from(pos) - c).abs());
        before = pos;
    }
    worst
}

/// Table rate over 0.5 s windows after spin-up, relative to omega.
fn worst_rate_error(rec: &Record, report: &StreamReport, cfg: &StreamConfig) -> f64 {
    let want = cfg.omega_radps / std::f64::consts::TAU * f64::from(SHAFT_STEPS_PER_REV) / f64::from(HZ);
    let from = report.shaft.start_clock + ((cfg.spin_up_s + 0.05) * f64::from(HZ)) as u64;
    let to = report.shaft.start_clock + (report.motion.hold_until_s * f64::from(HZ)) as u64;
    let steps: Vec<u64> = rec.steps[1]
        .iter()
        .map(|s| s.0)
        .filter(|&t| t >= from && t <= to)
        .collect();
    let window = (0.5 * f64::from(HZ)) as u64;
    let mut worst: f64 = 0.0;
    let mut i = 0;
    while i < steps.len() {
        let j = steps[i..]
            .iter()
            .position(|&t| t > steps[i] + window)
            .map_or(steps.len() - 1, |k| i + k - 1);
        if j > i + 100 {
            let rate = (j - i) as f64 / (steps[j] - steps[i]) as f64;
            worst = worst.max((rate / want - 1.0).abs());
        }
        i = j + 1;
    }
    worst
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clean_run_tracks_the_profile_within_one_step() {
    let sim = Sim::start(config(20_000), Faults::default()).expect("pty");
    let p = profile(6.0);
    let report = run(&sim, &p).await.expect("streams");
    let rec = sim.stop();
    assert!(rec.shutdowns.is_empty(), "no shutdown: {:?}", rec.shutdowns);
    let final_pos = rec.steps[0].last().map(|s| s.1).expect("reel moved");
    assert_eq!(final_pos, 12_800, "0.32 m at 40000 steps/m");
    // The clamp pin moved exactly at the MCU clock the host scheduled, however late its message came.
    let scheduled = report.reel.start_clock - (stream_config().release_lead_s * f64::from(HZ)) as u64;
    assert_eq!(rec.released_at, Some(scheduled), "release on the MCU clock");
    let worst = reel_error(&rec, &report, &p);
    assert!(worst <= 1.0, "executed reel position off by {worst} steps");
    let rate = worst_rate_error(&rec, &report, &stream_config());
    assert!(rate < 1e-3, "table rate off by {rate:e} relative");
    eprintln!("clean run: {} reel segments, {} shaft segments, worst reel error {worst:.3} steps, table rate within {rate:.1e}", report.reel.segments.len(), report.shaft.segments.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lossy_link_executes_identical_motion() {
    let faults = Faults {
        corrupt_rate: 0.01,
        drop_rate: 0.01,
        latency_ms: 1.0,
        jitter_ms: 1.0,
        seed: 99,
        ..Faults::default()
    };
    let sim = Sim::start(config(20_000), faults).expect("pty");
    let p = profile(6.0);
    // The paper rig's 1 s at speed before release: telemetry on this link can lag by a few
    // hundred ms (retransmission back-off), and the release waits until it shows the table's rate.
    let cfg = StreamConfig {
        settle_s: 1.0,
        ..stream_config()
    };
    let link = SerialLink::open(&sim.device).expect("open");
    let mut rig = Rig::connect(link).await.expect("handshake through the noise");
    let (_keep, stop) = tokio::sync::watch::channel(false);
    let mut depth: Vec<(u64, u16)> = Vec::new();
    let streamed = rig
        .stream_with(&p, &cfg, stop, &mut |e| {
            if let tetherlab::link::events::StreamEvent::Telemetry(t) = e {
                depth.push((t.clock, t.queue_depth[Axis::Reel]));
            }
        })
        .await;
    let rec = sim.stop();
    let (report, _, stats) = streamed.unwrap_or_else(|e| {
        let last_reel = rec.steps[0].last().copied();
        panic!(
            "streams through the noise: {e}; the simulator saw: last reel step {last_reel:?}, \
             longest host silence {} ticks, host gaps over 100 ms {:?}, its own longest loop gap {} us, {:?}",
            rec.stats.longest_host_silence_ticks,
            rec.host_gaps.iter().filter(|&&g| g > 100_000).collect::<Vec<_>>(),
            rec.longest_loop_gap_us,
            rec.stats
        )
    });
    // Identical motion: the executed steps are exactly the plan's, none lost or doubled.
    let planned: Vec<u64> = tetherlab::link::steps::execute(&report.reel)
        .iter()
        .map(|s| s.0)
        .collect();
    let executed: Vec<u64> = rec.steps[0].iter().map(|s| s.0).collect();
    assert_eq!(executed, planned);
    assert!(reel_error(&rec, &report, &p) <= 1.0);
    let lead_ms = least_queued_lead_s(&report.reel, &depth, cfg.lookahead_s) * 1e3;
    eprintln!(
        "lossy link: the reel's queue held at least {lead_ms:.0} ms of motion (the host sent {:.0} ms ahead)",
        stats.min_ahead_s * 1e3
    );
    // Under 1 % corruption and a busy PC the held motion fell to 165 ms, and in 1 of 4 runs of
    // this binary beside two CPU hogs to nothing (an underrun), before the link's repair was fixed.
    assert!(
        lead_ms > 500.0,
        "the link fell behind: {lead_ms:.0} ms of motion left in the queue"
    );
}

/// The least motion the MCU's reel queue held ahead of its clock while more
/// was to come [s], from the queue depths in telemetry `(clock, depth)`: the
/// margin a link stall has before the queue underruns.
fn least_queued_lead_s(plan: &tetherlab::link::steps::StepPlan, depth: &[(u64, u16)], lookahead_s: f64) -> f64 {
    let ends: Vec<u64> = plan.segment_ends().collect();
    let last = *ends.last().expect("a reel plan");
    let more_to_come = last.saturating_sub((lookahead_s * f64::from(HZ)) as u64);
    depth
        .iter()
        .filter(|&&(clock, _)| clock >= plan.start_clock && clock < more_to_come)
        .map(|&(clock, d)| {
            let running = ends.partition_point(|&e| e <= clock);
            let queued_end = running + usize::from(d).max(1) - 1;
            (ends[queued_end.min(ends.len() - 1)] - clock) as f64 / f64::from(HZ)
        })
        .fold(f64::INFINITY, f64::min)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn disconnect_stops_every_axis_and_the_host_reports_it() {
    let sim = Sim::start(
        config(20_000),
        Faults {
            disconnect_at_s: Some(3.0),
            ..Faults::default()
        },
    )
    .expect("pty");
    let err = run(&sim, &profile(6.0)).await.expect_err("the run must abort");
    assert!(
        matches!(err, LinkError::Disconnected(_) | LinkError::Io { .. }),
        "{err}"
    );
    std::thread::sleep(std::time::Duration::from_millis(600));
    let rec = sim.stop();
    assert!(rec.disconnected);
    assert!(
        rec.shutdowns.iter().any(|s| s.0 == ShutdownReason::HeartbeatTimeout),
        "{:?}",
        rec.shutdowns
    );
    let last_step = rec
        .steps
        .iter()
        .filter_map(|s| s.last())
        .map(|s| s.0)
        .max()
        .expect("moved");
    assert!(
        last_step <= rec.last_host_frame + 250_000,
        "a step {} us after the last host frame",
        last_step - rec.last_host_frame
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mcu_reset_mid_run_is_reported() {
    let sim = Sim::start(
        config(20_000),
        Faults {
            reset_at_s: Some(3.0),
            ..Faults::default()
        },
    )
    .expect("pty");
    let err = run(&sim, &profile(6.0)).await.expect_err("the run must abort");
    assert!(
        matches!(
            err,
            LinkError::Reset | LinkError::Disconnected(_) | LinkError::Io { .. }
        ),
        "{err}"
    );
    assert_eq!(err, LinkError::Reset, "the reset itself must be recognised");
    drop(sim);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn profile_outside_the_limits_is_refused_before_any_motion() {
    // The reel may travel only 0.2 m; the profile needs 0.32 m.
    let sim = Sim::start(config(8_000), Faults::default()).expect("pty");
    let err = run(&sim, &profile(6.0)).await.expect_err("refused");
    assert!(matches!(err, LinkError::Limits(_)), "{err}");
    std::thread::sleep(std::time::Duration::from_millis(100));
    let rec = sim.stop();
    assert!(rec.steps.iter().all(Vec::is_empty), "nothing moved");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn physics_follows_the_executed_reel_motion() {
    use tetherlab::dynamics::{Model, ModelParams};
    use tetherlab::simulate::{simulate, SimOptions};
    let model = Model::new(&ModelParams::preset("rig-paper").expect("preset"));
    let p = profile(6.0);
    let physics = hil_sim::physics::Physics::new(model.clone(), p.at(0.0).l1_m, f64::from(REEL_STEPS_PER_M));
    let sim = Sim::start_with_physics(config(20_000), Faults::default(), Some(physics)).expect("pty");
    let report = run(&sim, &p).await.expect("streams");
    let rec = sim.stop();
    let reference = simulate(
        &model,
        &p,
        &SimOptions {
            samples: 6001,
            ..SimOptions::default()
        },
    )
    .expect("integrates");
    let t0 = report.reel.start_clock as f64 / f64::from(HZ);
    let (mut worst, mut peak, mut compared) = (0.0_f64, 0.0_f64, 0);
    for truth in &rec.truth {
        let t = truth.t_s - t0;
        if !(0.0..=6.0).contains(&t) {
            continue;
        }
        let k = ((t / 6.0) * 6000.0).round() as usize;
        let r = &reference.samples[k];
        let dt = t - r.t_s;
        let th1 = r.angles[0] + r.angles[2] * dt;
        let th2 = r.angles[1] + r.angles[3] * dt;
        worst = worst
            .max((truth.theta1_rad - th1).abs())
            .max((truth.theta2_rad - th2).abs());
        peak = peak.max(th1.abs()).max(th2.abs());
        assert!(
            (truth.l1_m - r.profile.l1_m).abs() < 1e-4,
            "L1 at {t:.3} s: {} vs {}",
            truth.l1_m,
            r.profile.l1_m
        );
        compared += 1;
    }
    assert!(compared > 500, "{compared} truth samples in the transit");
    assert!(peak > 0.02, "the transit excites a real libration: {peak}");
    assert!(
        worst < 0.01 * peak,
        "true angles off the ideal-profile simulation by {worst:.2e} rad (peak {peak:.3})"
    );
    eprintln!("physics: worst |truth - ideal| {worst:.2e} rad against a peak of {peak:.3} rad");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_steps_are_lost_from_the_executed_motion() {
    let sim = Sim::start(
        config(20_000),
        Faults {
            stall_rate: 0.02,
            seed: 5,
            ..Faults::default()
        },
    )
    .expect("pty");
    let p = profile(3.0);
    run(&sim, &p)
        .await
        .expect("streams: a stall is invisible to the host without an encoder");
    let rec = sim.stop();
    let final_pos = rec.steps[0].last().map(|s| s.1).expect("moved");
    let lost = 12_800 - final_pos;
    assert!((100..=400).contains(&lost), "about 2 % of 12800 steps lost, got {lost}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fast_mode_runs_the_same_motion_on_virtual_time() {
    let sim = Sim::start(
        config(20_000),
        Faults {
            time_scale: Some(8.0),
            ..Faults::default()
        },
    )
    .expect("pty");
    let p = profile(6.0);
    let wall = std::time::Instant::now();
    let report = run(&sim, &p).await.expect("streams");
    let wall_s = wall.elapsed().as_secs_f64();
    let rec = sim.stop();
    assert_eq!(rec.steps[0].last().map(|s| s.1), Some(12_800));
    let worst = reel_error(&rec, &report, &p);
    assert!(worst <= 1.0, "executed reel position off by {worst} steps");
    assert!(worst_rate_error(&rec, &report, &stream_config()) < 1e-3);
    eprintln!(
        "fast mode x8: {:.1} s of rig time in {wall_s:.2} s",
        rec.now as f64 / f64::from(HZ)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_request_halts_the_reel_and_ramps_the_shaft_down_without_a_shutdown() {
    use tetherlab::link::session::{Phase, StreamEnd, StreamEvent};
    let sim = Sim::start(config(20_000), Faults::default()).expect("pty");
    let p = profile(6.0);
    let link = SerialLink::open(&sim.device).expect("open");
    let mut rig = Rig::connect(link).await.expect("handshake");
    let (stop_tx, stop) = tokio::sync::watch::channel(false);
    // The phases as the stream core reports them.
    let mut phases = Vec::new();
    let stopper = tokio::spawn(async move {
        // spin-up 1 s + settle 0.5 s + lead 0.5 s, then 2 s into the transit.
        tokio::time::sleep(std::time::Duration::from_secs(4)).await;
        let _ = stop_tx.send(true);
        stop_tx
    });
    let (report, end, stats) = rig
        .stream_with(&p, &stream_config(), stop, &mut |e| {
            if let StreamEvent::Phase { phase, .. } = e {
                phases.push(phase);
            }
        })
        .await
        .expect("a controlled stop is not an error");
    drop(stopper.await);
    let rec = sim.stop();
    assert_eq!(end, StreamEnd::Stopped);
    assert_eq!(
        phases,
        [
            Phase::SpinUp,
            Phase::Release,
            Phase::Transit,
            Phase::Stop,
            Phase::Aborted
        ],
        "stopped during the transit"
    );
    assert!(
        rec.shutdowns.iter().all(|s| s.0 == ShutdownReason::Reset),
        "no shutdown: {:?}",
        rec.shutdowns
    );
    let reel_final = rec.steps[0].last().map(|s| s.1).expect("reel moved");
    assert!(
        reel_final > 0 && reel_final < 12_800,
        "reel halted mid-transit at {reel_final}"
    );
    // The shaft decelerates to rest: step spacing grows over its last steps.
    let shaft = &rec.steps[1];
    let gaps: Vec<u64> = shaft.windows(2).map(|w| w[1].0 - w[0].0).collect();
    let n = gaps.len();
    assert!(
        gaps[n - 1] > 4 * gaps[n / 2],
        "last gap {} vs mid {}",
        gaps[n - 1],
        gaps[n / 2]
    );
    let stop_clock = shaft.last().expect("steps").0;
    let planned_end = report.shaft.start_clock + (report.motion.duration_s() * f64::from(HZ)) as u64;
    assert!(stop_clock < planned_end, "stopped before the planned end");
    assert!(
        stats.min_lead_s > 0.0,
        "every segment reached the MCU before its first step"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_host_honours_an_mcu_window_of_two() {
    let mut cfg = config(20_000);
    cfg.receive_window = 2;
    let sim = Sim::start(cfg, Faults::default()).expect("pty");
    let p = profile(3.0);
    run(&sim, &p).await.expect("streams through a window of 2");
    let rec = sim.stop();
    assert!(rec.shutdowns.is_empty(), "{:?}", rec.shutdowns);
    assert_eq!(rec.steps[0].last().map(|s| s.1), Some(12_800));
    assert_eq!(
        rec.stats.rx_overruns, 0,
        "never more data frames in flight than the MCU buffers"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_host_connects_to_the_running_mcu_and_runs_a_profile() {
    let sim = Sim::start(config(20_000), Faults::default()).expect("pty");
    // The first host dies in the middle of a transit (its process gone: the port closes).
    let first = async {
        let link = SerialLink::open(&sim.device)?;
        let mut rig = Rig::connect(link).await?;
        rig.stream(&profile(3.0), &stream_config()).await
    };
    let cut = tokio::time::timeout(std::time::Duration::from_secs(3), first).await;
    assert!(cut.is_err(), "the first host was cut off mid-run");
    let at_cut = sim.record();
    assert!(at_cut.steps[0].len() > 100, "the reel had moved");
    // A new host at once: it starts its link at seq 0; the MCU expects the old host's next seq.
    // The dead host's I/O thread releases the port's lock as it ends.
    let mut link = SerialLink::open(&sim.device);
    for _ in 0..50 {
        if link.is_ok() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
        link = SerialLink::open(&sim.device);
    }
    let link = link.expect("reopen the port");
    let mut rig = Rig::connect(link).await.expect("the restarted host connects");
    assert!(
        matches!(
            rig.info.shutdown_at_connect,
            Some(ShutdownReason::SessionReset | ShutdownReason::HeartbeatTimeout)
        ),
        "the old motion was stopped: {:?}",
        rig.info.shutdown_at_connect
    );
    let start = sim.record().steps[0].last().map_or(0, |s| s.1);
    // The climber is wherever the cut left it: run back from there.
    let back = start as f64 / f64::from(REEL_STEPS_PER_M);
    let p = SampledProfile::from_knots(vec![0.0, 2.0], vec![0.04 + back, 0.04], None, None);
    rig.stream(&p, &stream_config())
        .await
        .expect("the second host runs a profile");
    drop(rig);
    let rec = sim.stop();
    assert_eq!(rec.steps[0].last().map(|s| s.1), Some(0), "back at the start");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_during_the_spin_up_keeps_the_subsatellite_clamped() {
    use tetherlab::link::session::StreamEnd;
    let sim = Sim::start(config(20_000), Faults::default()).expect("pty");
    let link = SerialLink::open(&sim.device).expect("open");
    let mut rig = Rig::connect(link).await.expect("handshake");
    let (stop_tx, stop) = tokio::sync::watch::channel(false);
    let stopper = tokio::spawn(async move {
        // The release, scheduled before anything moved, is due at
        // lead 0.5 s + spin-up 1 s + settle 0.5 s - 0.05 s = 1.95 s.
        tokio::time::sleep(std::time::Duration::from_millis(1_700)).await;
        let _ = stop_tx.send(true);
        stop_tx
    });
    let (_, end, stats) = rig
        .stream_with(&profile(3.0), &stream_config(), stop, &mut |_| {})
        .await
        .expect("a controlled stop");
    drop(stopper.await);
    let rec = sim.stop();
    assert_eq!(end, StreamEnd::Stopped);
    assert_eq!(rec.released_at, None, "the scheduled release was cancelled");
    assert_eq!(stats.release, None);
    assert!(rec.shutdowns.is_empty(), "{:?}", rec.shutdowns);
}
