//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod http;
pub mod webdriver;

use std::process::{Command, Output};

use tetherlab::dynamics::{Model, ModelParams, OrbitParams, RigParams};

/// The paper's orbit.
pub fn orbit() -> Model {
    Model::new(&ModelParams::Orbit(OrbitParams::default()))
}

/// The paper's rig at `phi_deg` with damping ratio `zeta`.
pub fn rig(phi_deg: f64, zeta: f64) -> Model {
    Model::new(&ModelParams::Rig(RigParams {
        phi_deg,
        damping_ratio: zeta,
        ..RigParams::default()
    }))
}

/// Both undamped models, named.
pub fn undamped_models() -> Vec<(&'static str, Model)> {
    vec![("orbit", orbit()), ("rig", rig(12.0, 0.0))]
}

/// Upward zero crossings of `x(t)`, refined by one Newton step with the rate `xd`.
pub fn upward_crossings(t: &[f64], x: &[f64], xd: &[f64]) -> Vec<f64> {
    (1..t.len())
        .filter(|&k| x[k - 1] < 0.0 && x[k] >= 0.0)
        .map(|k| {
            let j = if x[k].abs() < x[k - 1].abs() { k } else { k - 1 };
            t[j] - x[j] / xd[j]
        })
        .collect()
}

/// Local maxima of `x`, refined by a parabola through the three samples around each.
pub fn maxima(t: &[f64], x: &[f64]) -> Vec<(f64, f64)> {
    (1..t.len() - 1)
        .filter(|&k| x[k] > x[k - 1] && x[k] >= x[k + 1])
        .map(|k| {
            let (a, b, c) = (x[k - 1], x[k], x[k + 1]);
            let denom = a - 2.0 * b + c;
            let off = if denom == 0.0 { 0.0 } else { 0.5 * (a - c) / denom };
            let dt = t[k + 1] - t[k];
            (t[k] + off * dt, b - 0.25 * (a - c) * off)
        })
        .collect()
}

/// Runs the `tetherlab` binary with `args` and collects its output.
pub fn tetherlab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tetherlab"))
        .args(args)
        .output()
        .expect("runs")
}

/// The firmware image for QEMU, built (incrementally) by `scripts/build-qemu-firmware`.
pub fn qemu_image() -> std::path::PathBuf {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let status = Command::new(repo.join("scripts/build-qemu-firmware"))
        .stdout(std::process::Stdio::null())
        .status()
        .expect("scripts/build-qemu-firmware runs");
    assert!(
        status.success(),
        "building the QEMU image failed: run scripts/setup first"
    );
    repo.join(tetherlab::qemu::DEFAULT_IMAGE)
}

/// The paper rig with a shorter observation and the calibration by absolute path.
pub fn short_config(dir: &std::path::Path, observe_orbits: f64) -> std::path::PathBuf {
    let text =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/paper-rig.toml"))
            .expect("paper rig");
    let cal = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("calibration/paper-camera.toml");
    let text = text
        .replace("observe_orbits = 2.0", &format!("observe_orbits = {observe_orbits}"))
        .replace(
            "calibration = \"paper-camera.toml\"",
            &format!("calibration = {:?}", cal.display().to_string()),
        );
    assert!(text.contains(&format!("observe_orbits = {observe_orbits}")));
    let p = dir.join("rig.toml");
    std::fs::write(&p, text).expect("write");
    p
}

/// A constant-speed descent of the paper rig, 0.04 -> 0.36 m in `tf_s`, as
/// its reel runs it (`check::reel_constant_speed`: smooth ramps that keep the
/// tethers taut). A transit too short to ramp keeps the ideal steps (too fast
/// for the reel: for tests of the refusal).
pub fn descent(dir: &std::path::Path, tf_s: f64) -> std::path::PathBuf {
    use tetherlab::dynamics::{Model, ModelParams};
    use tetherlab::profile::{ConstantSpeed, Direction};
    let p = dir.join(format!("descent_{tf_s}.csv"));
    let model = Model::new(&ModelParams::preset("rig-paper").expect("preset"));
    let profile = tetherlab::check::reel_constant_speed(&model, Direction::Descent, tf_s)
        .or_else(|_| ConstantSpeed::new(0.04, 0.36, tf_s, None))
        .expect("a profile");
    let file = std::fs::File::create(&p).expect("create");
    tetherlab::profile::write_csv(std::io::BufWriter::new(file), &profile, 201).expect("write");
    p
}

/// `tetherlab dry-run --config cfg --profile profile --runs-dir runs --name name`, output piped.
pub fn dry_run_command(
    cfg: &std::path::Path,
    profile: &std::path::Path,
    runs: &std::path::Path,
    name: &str,
) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tetherlab"));
    c.arg("dry-run")
        .arg("--config")
        .arg(cfg)
        .arg("--profile")
        .arg(profile)
        .arg("--runs-dir")
        .arg(runs)
        .arg("--name")
        .arg(name)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    c
}

/// The run directory a `run` or `dry-run` printed (`run directory: ...`).
pub fn run_dir(out: &Output) -> std::path::PathBuf {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().find_map(|l| l.strip_prefix("run directory: "));
    std::path::PathBuf::from(line.unwrap_or_else(|| {
        panic!(
            "no run directory in\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    }))
}

/// A run directory's `summary.json`.
pub fn summary(dir: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).expect("valid JSON")
}

/// A child's stderr read on a thread of its own, so a test can wait for an
/// event the child logs (a phase change) instead of sleeping, and still read
/// everything the child wrote once it has ended. Run the child with
/// `RUST_LOG=info` (see [`logging_phases`]) to see its phase changes.
pub struct Stderr {
    seen: std::sync::Arc<(std::sync::Mutex<String>, std::sync::Condvar)>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Stderr {
    /// Takes `child`'s piped stderr.
    pub fn of(child: &mut std::process::Child) -> Self {
        use std::io::BufRead;
        let pipe = child.stderr.take().expect("stderr piped");
        let seen = std::sync::Arc::new((std::sync::Mutex::new(String::new()), std::sync::Condvar::new()));
        let s = seen.clone();
        let reader = std::thread::spawn(move || {
            for line in std::io::BufReader::new(pipe).lines().map_while(Result::ok) {
                let (text, cv) = &*s;
                let mut t = text.lock().expect("lock");
                t.push_str(&line);
                t.push('\n');
                cv.notify_all();
            }
        });
        Self {
            seen,
            reader: Some(reader),
        }
    }

    /// Blocks until a line containing `pat` has been written; panics with
    /// everything read after `patience`.
    pub fn wait_for(&self, pat: &str, patience: std::time::Duration) {
        let (text, cv) = &*self.seen;
        let t = text.lock().expect("lock");
        let (t, timeout) = cv.wait_timeout_while(t, patience, |t| !t.contains(pat)).expect("lock");
        assert!(!timeout.timed_out(), "no `{pat}` within {patience:?}:\n{}", *t);
    }

    /// What the child has written so far.
    pub fn text(&self) -> String {
        self.seen.0.lock().expect("lock").clone()
    }

    /// Everything the child wrote (call once it has ended).
    pub fn all(mut self) -> String {
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.seen.0.lock().expect("lock").clone()
    }
}

/// `cmd` logging at info level, so its phase changes (`phase=Transit`) reach its stderr.
pub fn logging_phases(cmd: &mut Command) -> &mut Command {
    cmd.env("RUST_LOG", "info")
}

/// Waits until the one run under `runs` has logged the reel at `steps` or
/// beyond (its `telemetry.csv`, column `reel_steps`): the event "the reel is
/// well into its transit". Panics after `patience`.
pub fn wait_for_reel(runs: &std::path::Path, steps: i64, patience: std::time::Duration) {
    let waiting = tetherlab::clock::Stopwatch::start();
    let reel_at = || -> Option<i64> {
        let dir = std::fs::read_dir(runs).ok()?.next()?.ok()?.path();
        let text = std::fs::read_to_string(dir.join("telemetry.csv")).ok()?;
        text.lines().last()?.split(',').nth(3)?.parse().ok()
    };
    while reel_at().is_none_or(|r| r < steps) {
        assert!(
            waiting.elapsed() < patience,
            "the reel did not reach {steps} steps within {patience:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// Two CPU-bound threads at normal priority (one per core) until dropped.
pub struct BusyLoops(
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    Vec<std::thread::JoinHandle<u64>>,
);

impl BusyLoops {
    /// `n` loops.
    pub fn start(n: usize) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    }
                    x
                })
            })
            .collect();
        Self(stop, threads)
    }
}

impl Drop for BusyLoops {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.1.drain(..) {
            let _ = t.join();
        }
    }
}
