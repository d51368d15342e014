//! `tetherlab-sim`: the simulated rig firmware on a pseudo-terminal. Prints
//! the device path on stdout (first line), then runs until killed or until
//! `--seconds` have passed; shutdowns are reported on stderr.

use anyhow::Context;
use clap::Parser;
use hil_sim::firmware::FirmwareConfig;
use hil_sim::runtime::{Faults, Sim};

/// Simulated rig firmware behind a pseudo-terminal.
#[derive(Debug, Parser)]
#[command(name = "tetherlab-sim", version, about)]
struct Args {
    /// Probability that a byte is corrupted, each direction.
    #[arg(long, default_value_t = 0.0)]
    sim_corrupt_rate: f64,
    /// Probability that a frame is dropped, each direction.
    #[arg(long, default_value_t = 0.0)]
    sim_drop_rate: f64,
    /// Added one-way latency [ms].
    #[arg(long, default_value_t = 0.0)]
    sim_latency_ms: f64,
    /// Extra uniform latency up to this [ms].
    #[arg(long, default_value_t = 0.0)]
    sim_jitter_ms: f64,
    /// Pull the cable at this time [s].
    #[arg(long)]
    sim_disconnect_at_s: Option<f64>,
    /// Reboot the MCU at this time [s].
    #[arg(long)]
    sim_reset_at_s: Option<f64>,
    /// Probability that a reel step stalls.
    #[arg(long, default_value_t = 0.0)]
    sim_stall_rate: f64,
    /// Seed of the fault generator.
    #[arg(long, default_value_t = 1)]
    sim_seed: u64,
    /// Fast mode: run the MCU clock this many times faster than real time.
    #[arg(long)]
    sim_time_scale: Option<f64>,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long)]
    seconds: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    for (name, p) in [
        ("--sim-corrupt-rate", a.sim_corrupt_rate),
        ("--sim-drop-rate", a.sim_drop_rate),
        ("--sim-stall-rate", a.sim_stall_rate),
    ] {
        anyhow::ensure!(
            (0.0..=1.0).contains(&p),
            "{name} must be a probability in [0, 1], got {p}"
        );
    }
    let faults = Faults {
        corrupt_rate: a.sim_corrupt_rate,
        drop_rate: a.sim_drop_rate,
        latency_ms: a.sim_latency_ms,
        jitter_ms: a.sim_jitter_ms,
        disconnect_at_s: a.sim_disconnect_at_s,
        reset_at_s: a.sim_reset_at_s,
        stall_rate: a.sim_stall_rate,
        seed: a.sim_seed,
        time_scale: a.sim_time_scale,
    };
    if let Some(s) = a.sim_time_scale {
        anyhow::ensure!(s > 0.0 && s.is_finite(), "--sim-time-scale must be > 0, got {s}");
    }
    let sim = Sim::start(FirmwareConfig::paper_rig(), faults).context("cannot open a pseudo-terminal")?;
    println!("{}", sim.device.display());
    let start = std::time::Instant::now();
    let mut reported = 0;
    while a.seconds.is_none_or(|s| start.elapsed().as_secs_f64() < s) {
        std::thread::sleep(std::time::Duration::from_millis(50));
        let rec = sim.record();
        for (reason, clock) in rec.shutdowns.iter().skip(reported) {
            eprintln!("tetherlab-sim: shutdown {reason:?} at MCU clock {clock}");
        }
        reported = rec.shutdowns.len();
    }
    Ok(())
}
