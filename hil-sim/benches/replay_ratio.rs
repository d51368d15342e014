//! `tetherlab replay` against OpenCV's decode-only `VideoCapture` loop, as
//! whole processes side by side on the same files, median of 3, wall and CPU
//! time on this machine, and the ratio (issue 23's acceptance: replay at
//! least 3x as fast as decode-only). The recordings are made here by the
//! simulated camera (sensor noise, blur, lens distortion; its JPEG at
//! quality 90 with a restart marker every 4 MCUs, and again without
//! restart markers, as some cameras write): 416 frames at
//! 1280x1024 from a co-rotating camera (`calibration/example.toml`) and 300
//! at 2448x2048 from a fixed one (`calibration/paper-camera-fixed-5mp.toml`),
//! 60 fps MJPEG. Each replay's angles are also compared with the truth.
//!
//! Needs the release binary: `cargo build --release -p tetherlab`, then
//! `cargo bench -p hil-sim --bench replay_ratio` (or `bench/replay-vs-decode.sh`).
//! `TETHERLAB_BIN` points elsewhere; `REPLAY_BENCH_KEEP=dir` keeps the recordings.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use hil_sim::camera::{Camera, CameraOptions, MarkerTruth};
use nix::sys::resource::{getrusage, UsageWho};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{VideoCapture, CAP_ANY};
use tetherlab::csv_rows::{
    self,
    run::{FrameTimeRow, TruthRow},
};
use tetherlab::vision::avi::AviWriter;
use tetherlab::vision::Calibration;

const FPS: f64 = 60.0;

/// One recording of the bench.
struct Case {
    name: &'static str,
    frames: usize,
    calibration: String,
    /// Whether the camera writes restart markers (every 4 MCUs).
    restart_rows: bool,
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "--decode-only") {
        return decode_only(Path::new(&args[k + 1]));
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let bin = std::env::var_os("TETHERLAB_BIN").map_or(root.join("target/release/tetherlab"), PathBuf::from);
    anyhow::ensure!(
        bin.exists(),
        "{} is missing: run `cargo build --release -p tetherlab` first",
        bin.display()
    );
    let tmp = tempfile::tempdir()?;
    let dir = std::env::var_os("REPLAY_BENCH_KEEP").map_or(tmp.path().to_path_buf(), PathBuf::from);
    println!("| recording | frames | `tetherlab replay` | OpenCV decode-only | replay vs decode-only | th1/th2 RMS vs truth |");
    println!("|---|---|---|---|---|---|");
    for case in cases(&root)? {
        let rec = dir.join(case.name);
        if !rec.join("video.avi").exists() {
            record(&case, &rec)?;
        }
        let cal = rec.join("calibration.toml");
        std::fs::write(&cal, &case.calibration)?;
        let video = rec.join("video.avi");
        let out = rec.join("replay");
        let mut replay = Command::new(&bin);
        replay
            .arg("replay")
            .arg(&video)
            .arg("--calibration")
            .arg(&cal)
            .arg("--out")
            .arg(&out);
        let mut decode = Command::new(std::env::current_exe()?);
        decode.arg("--decode-only").arg(&video);
        let (r, d) = (median_of_3(&mut replay)?, median_of_3(&mut decode)?);
        let rms = rms_against_truth(&out.join("tracking.csv"), &rec.join("truth.csv"))?;
        println!(
            "| {} | {} | {:.2} s wall, {:.2} s CPU | {:.2} s wall, {:.2} s CPU | {:.2}x as fast | {:.2} / {:.2} mrad |",
            case.name,
            case.frames,
            r.0,
            r.1,
            d.0,
            d.1,
            d.0 / r.0,
            rms[0] * 1e3,
            rms[1] * 1e3
        );
    }
    Ok(())
}

/// The two recordings: calibration text and length.
fn cases(root: &Path) -> anyhow::Result<Vec<Case>> {
    let co = std::fs::read_to_string(root.join("calibration/example.toml"))?;
    let fixed_5mp = std::fs::read_to_string(root.join("calibration/paper-camera-fixed-5mp.toml"))?;
    let mut cases = Vec::new();
    for restart_rows in [true, false] {
        cases.push(Case {
            name: if restart_rows {
                "1280x1024-co-rotating"
            } else {
                "1280x1024-co-rotating-no-restarts"
            },
            frames: 416,
            calibration: co.clone(),
            restart_rows,
        });
        cases.push(Case {
            name: if restart_rows {
                "2448x2048-fixed"
            } else {
                "2448x2048-fixed-no-restarts"
            },
            frames: 300,
            calibration: fixed_5mp.clone(),
            restart_rows,
        });
    }
    Ok(cases)
}

/// A climber transit with both tethers librating, on a turning table.
fn record(case: &Case, dir: &Path) -> anyhow::Result<()> {
    let cal = Calibration::from_toml_str(&case.calibration, case.name)?;
    let cam = Camera::new(&cal, CameraOptions::default());
    let states: Vec<MarkerTruth> = (0..case.frames)
        .map(|k| {
            let t = k as f64 / FPS;
            let l1 = 0.10 + 0.2 * t / (case.frames as f64 / FPS);
            let th = [
                0.05 * (2.0 * std::f64::consts::PI * 0.4 * t).sin(),
                0.08 * (3.1 * t + 1.0).sin(),
            ];
            let reel = cal.table.reel_m;
            let c = [reel[0] - l1 * th[0].cos(), reel[1] - l1 * th[0].sin()];
            let l2 = 0.40 - l1;
            let s = [c[0] - l2 * th[1].cos(), c[1] - l2 * th[1].sin()];
            // The truth in the tracker's own convention (physics.md's angles of the chain).
            let (th1, th2) = tetherlab::vision::angles(reel, c, s);
            MarkerTruth {
                t_s: t,
                l1_m: l1,
                theta_rad: [th1, th2],
                climber_m: c,
                sub_m: s,
                shaft_rad: 0.3 * t,
            }
        })
        .collect();
    // Written as a dry-run records the simulated camera's stream: its JPEGs
    // (quality 90, the stream's), as they came, in an MJPEG AVI.
    std::fs::create_dir_all(dir)?;
    let (w, h) = cam.size_px();
    let mut avi = AviWriter::create(&dir.join("video.avi"), w as u32, h as u32, FPS)?;
    let mut times = csv_rows::create::<FrameTimeRow>(&dir.join("frame_times.csv"))?;
    let mut truth = csv_rows::create::<TruthRow>(&dir.join("truth.csv"))?;
    for (k, s) in states.iter().enumerate() {
        avi.write_jpeg(&hil_sim::stream::encode_jpeg(
            &cam.render(s, k as u64)?,
            90,
            case.restart_rows,
        )?)?;
        times.serialize(FrameTimeRow {
            frame: k as u64,
            t_s: s.t_s,
        })?;
        truth.serialize(TruthRow::of(k as u64, s.t_s, &cam.truth(s), true))?;
    }
    avi.finish()?;
    times.flush()?;
    truth.flush()?;
    Ok(())
}

/// Runs `cmd` three times: the median wall time and its CPU time (user +
/// system, from the children's rusage) [s].
fn median_of_3(cmd: &mut Command) -> anyhow::Result<(f64, f64)> {
    let mut runs = Vec::new();
    for _ in 0..3 {
        let before = cpu_s(getrusage(UsageWho::RUSAGE_CHILDREN)?);
        let t = Instant::now();
        let o = cmd.output()?;
        let wall = t.elapsed().as_secs_f64();
        anyhow::ensure!(o.status.success(), "{cmd:?}: {}", String::from_utf8_lossy(&o.stderr));
        runs.push((wall, cpu_s(getrusage(UsageWho::RUSAGE_CHILDREN)?) - before));
    }
    runs.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(runs[1])
}

fn cpu_s(u: nix::sys::resource::Usage) -> f64 {
    let s = |t: nix::sys::time::TimeVal| t.tv_sec() as f64 + t.tv_usec() as f64 * 1e-6;
    s(u.user_time()) + s(u.system_time())
}

/// OpenCV's own read loop: every frame decoded, nothing else.
fn decode_only(video: &Path) -> anyhow::Result<()> {
    let mut cap = VideoCapture::from_file(video.to_str().unwrap_or_default(), CAP_ANY)?;
    anyhow::ensure!(cap.is_opened()?, "OpenCV cannot open {}", video.display());
    let mut m = Mat::default();
    let mut n = 0u64;
    while cap.read(&mut m)? && !m.empty() {
        n += 1;
    }
    anyhow::ensure!(n > 0, "no frames in {}", video.display());
    Ok(())
}

/// RMS of tracking.csv's filtered th1, th2 against truth.csv (interpolated) [rad].
fn rms_against_truth(tracking: &Path, truth: &Path) -> anyhow::Result<[f64; 2]> {
    let mut truth_rows: Vec<[f64; 3]> = Vec::new();
    let mut r = csv::Reader::from_path(truth)?;
    let h = r.headers()?.clone();
    let col = |h: &csv::StringRecord, name: &str| {
        h.iter()
            .position(|x| x == name)
            .ok_or_else(|| anyhow::anyhow!("no {name} column"))
    };
    let (t, a, b) = (col(&h, "t_s")?, col(&h, "theta1_rad")?, col(&h, "theta2_rad")?);
    for rec in r.records() {
        let rec = rec?;
        truth_rows.push([rec[t].parse()?, rec[a].parse()?, rec[b].parse()?]);
    }
    let mut r = csv::Reader::from_path(tracking)?;
    let h = r.headers()?.clone();
    let (t, a, b) = (col(&h, "t_s")?, col(&h, "theta1_rad")?, col(&h, "theta2_rad")?);
    let (mut sum, mut n) = ([0.0; 2], [0usize; 2]);
    for rec in r.records() {
        let rec = rec?;
        let ts: f64 = rec[t].parse()?;
        let k = truth_rows.partition_point(|s| s[0] <= ts);
        if k == 0 || k >= truth_rows.len() {
            continue;
        }
        let (p, q) = (truth_rows[k - 1], truth_rows[k]);
        let f = (ts - p[0]) / (q[0] - p[0]);
        for (j, c) in [a, b].into_iter().enumerate() {
            if let Ok(v) = rec[c].parse::<f64>() {
                sum[j] += (v - (p[j + 1] + f * (q[j + 1] - p[j + 1]))).powi(2);
                n[j] += 1;
            }
        }
    }
    anyhow::ensure!(n[0] > 0 && n[1] > 0, "no angles to compare");
    Ok([(sum[0] / n[0] as f64).sqrt(), (sum[1] / n[1] as f64).sqrt()])
}
