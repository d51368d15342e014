//! `tetherlab replay`: a camera recording into angle time series.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;

use serde::{Deserialize, Serialize};
use tetherlab::daemon::experiment::TrackingSection;
use tetherlab::plot::{plot_angles, AngleSeries};
use tetherlab::rig_config::FilterConfig;
use tetherlab::vision::fixed::ShaftAngles;
use tetherlab::vision::jpeg::JpegDecoder;
use tetherlab::vision::pipeline::{self, Backlog, Pipelined};
use tetherlab::vision::replay::{annotate, replay, write_tracking_csv, ReplayError, ReplayOptions, ReplaySummary, Row};
use tetherlab::vision::source::{Frame, FrameSource, FrameTimes, VideoFile};
use tetherlab::vision::track::{FrameTrack, Lookahead, TrackError};
use tetherlab::vision::Calibration;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// A run directory (its video, frame times, calibration, tether length and
    /// filter are taken from its run.toml, so the replay reproduces its
    /// tracking.csv), or a recording: any file OpenCV reads (MJPG AVI, MP4) or
    /// an image sequence like `img_%04d.png`.
    video: PathBuf,
    /// Calibration file (schema: calibration/README.md); required for a recording,
    /// taken from the run for a run directory.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Frame times CSV `frame,t_s` (default: frame_times.csv beside the video,
    /// else the container's; times that are guessed are reported as such).
    #[arg(long)]
    timestamps: Option<PathBuf>,
    /// Low-pass cutoff of the zero-phase filter [Hz] (default: the run's, else
    /// the rig config's default, 5 Hz).
    #[arg(long)]
    cutoff_hz: Option<f64>,
    /// Butterworth order (default: the run's, else 4).
    #[arg(long)]
    order: Option<usize>,
    /// Total tether length [m], to pick the markers among distractors
    /// (default: the run's, else the paper's rig, 0.40 m).
    #[arg(long)]
    tether_m: Option<f64>,
    /// Also write annotated.avi with the detected markers drawn.
    #[arg(long)]
    annotate: bool,
    /// Print summary.json's object on stdout instead of the one-line report.
    #[arg(long)]
    json: bool,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// What a replay reads, resolved from a run directory or the arguments.
#[derive(Debug, Serialize)]
struct Inputs {
    video: PathBuf,
    timestamps: Option<PathBuf>,
    calibration: PathBuf,
    cutoff_hz: f64,
    order: usize,
    tether_m: f64,
    /// The run directory the settings came from, if any.
    run: Option<PathBuf>,
    /// The run's telemetry (a fixed camera's table angle), if any.
    telemetry: Option<PathBuf>,
    /// The run's orbit period (its table rate) [s]: the plot's time axis in orbits.
    orbit_period_s: Option<f64>,
}

/// `summary.json` of a replay.
#[derive(Debug, Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    summary: &'a ReplaySummary,
    inputs: &'a Inputs,
    frame_times: &'a FrameTimes,
    frame_times_guessed: bool,
    /// Where a fixed camera's table angle came from: `telemetry`, `fiducial`
    /// (`co-rotating` needs none).
    table_angle: &'static str,
    /// A run directory whose host died before the run ended.
    #[serde(skip_serializing_if = "Option::is_none")]
    run_interrupted: Option<tetherlab::daemon::rundir::Interrupted>,
}

/// The `[tracking]` section of a run's `run.toml`.
#[derive(Debug, Deserialize)]
struct RunToml {
    tracking: TrackingSection,
}

/// What a replay reads: a recording's settings come from the arguments
/// (its calibration is required), a run directory's from its `run.toml`.
fn inputs(args: &ReplayArgs) -> anyhow::Result<Inputs> {
    if args.video.is_dir() {
        return run_dir_inputs(args, &args.video);
    }
    let defaults = FilterConfig::default();
    let calibration = args.calibration.clone().with_context(|| {
        format!(
            "{}: a recording needs --calibration FILE (a run directory brings its own)",
            args.video.display()
        )
    })?;
    Ok(Inputs {
        video: args.video.clone(),
        timestamps: args.timestamps.clone(),
        calibration,
        cutoff_hz: args.cutoff_hz.unwrap_or(defaults.cutoff_hz),
        order: args.order.unwrap_or(defaults.order),
        tether_m: args.tether_m.unwrap_or(0.40),
        run: None,
        telemetry: None,
        orbit_period_s: None,
    })
}

/// A run directory's inputs: its `run.toml`'s `[tracking]` section, each
/// setting replaced by the argument that gives it (with a warning: the
/// result then differs from the run's own tracking.csv).
fn run_dir_inputs(args: &ReplayArgs, dir: &Path) -> anyhow::Result<Inputs> {
    let path = dir.join("run.toml");
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "{} is a directory but not a run directory: cannot read {}",
            dir.display(),
            path.display()
        )
    })?;
    let run: RunToml = toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "{}: {} (a run recorded before run.toml had a [tracking] section: replay its video.avi with --calibration instead)",
            path.display(),
            e.message()
        )
    })?;
    let t = run.tracking;
    // The table rate [rad/s] the run was configured with, if it says.
    let omega = text.parse::<toml::Table>().ok().and_then(|v| {
        v.get("config")?
            .get("resolved")?
            .get("main_shaft")?
            .get("omega_radps")?
            .as_float()
    });
    warn_overrides(args);
    if let Some(i) = tetherlab::daemon::rundir::interrupted(dir) {
        eprintln!("replay: {}: {i}; replaying what it recorded", dir.display());
    }
    Ok(Inputs {
        video: dir.join(&t.video),
        timestamps: Some(args.timestamps.clone().unwrap_or_else(|| dir.join(&t.frame_times))),
        calibration: args.calibration.clone().unwrap_or_else(|| dir.join(&t.calibration)),
        cutoff_hz: args.cutoff_hz.unwrap_or(t.filter_cutoff_hz),
        order: args.order.unwrap_or(t.filter_order),
        tether_m: args.tether_m.unwrap_or(t.tether_m),
        run: Some(dir.to_path_buf()),
        telemetry: Some(dir.join("telemetry.csv")).filter(|p| p.exists()),
        orbit_period_s: omega.filter(|w| *w > 0.0).map(|w| std::f64::consts::TAU / w),
    })
}

/// Names the arguments that replace a run directory's own settings.
fn warn_overrides(args: &ReplayArgs) {
    let overridden: Vec<&str> = [
        ("--calibration", args.calibration.is_some()),
        ("--timestamps", args.timestamps.is_some()),
        ("--cutoff-hz", args.cutoff_hz.is_some()),
        ("--order", args.order.is_some()),
        ("--tether-m", args.tether_m.is_some()),
    ]
    .iter()
    .filter(|o| o.1)
    .map(|o| o.0)
    .collect();
    if !overridden.is_empty() {
        eprintln!(
            "replay: {} replace the run's own settings: the result will differ from its tracking.csv",
            overridden.join(", ")
        );
    }
}

/// Replays a recording or a run directory into `--out`: tracking.csv,
/// summary.json, angles.png (and annotated.avi, profile.png when asked for
/// or when the run re-planned), then the one-line report.
pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let inp = inputs(&args)?;
    let cal = Calibration::load(&inp.calibration)?;
    let file = open_video(&inp)?;
    let frame_times = file.frame_times().clone();
    let fps = file.fps().max(1.0);
    // Read on a thread of its own beside the tracking, and decode each frame's
    // predicted regions on one per core meanwhile; a recording drops nothing.
    let lookahead = Lookahead::new();
    // The tracking's OpenCV calls work on regions of a few thousand pixels:
    // OpenCV's own thread pool costs more than it gives there, and the cores
    // are the readers' (the same as the live capture).
    opencv::core::set_num_threads(1)?;
    let mut source = Pipelined::wrap(
        file,
        4,
        pipeline::one_per_core(),
        Backlog::Block,
        Some(lookahead.clone()),
    )?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let bar = progress_bar(source.len_hint());
    let shaft = match (&cal.fixed, &inp.telemetry) {
        (Some(_), Some(p)) => Some(ShaftAngles::from_telemetry_csv(p)?),
        _ => None,
    };
    let table_angle = match (&cal.fixed, &shaft) {
        (None, _) => "co-rotating",
        (Some(_), Some(_)) => "telemetry",
        (Some(_), None) => "fiducial",
    };
    let video_name = inp.video.display().to_string();
    let mut annotated = args
        .annotate
        .then(|| Annotated::new(args.out.join("annotated.avi"), fps));
    let result = track(
        &mut source,
        &cal,
        &inp,
        (shaft.as_ref(), lookahead),
        &bar,
        annotated.as_mut(),
    );
    bar.finish_and_clear();
    let (rows, summary) = result.with_context(|| format!("replay of {video_name} failed; no tracking.csv written"))?;
    write_csv(&args.out.join("tracking.csv"), &rows)?;
    let report = Report {
        summary: &summary,
        inputs: &inp,
        frame_times_guessed: frame_times.guessed(),
        frame_times: &frame_times,
        table_angle,
        run_interrupted: inp.run.as_deref().and_then(tetherlab::daemon::rundir::interrupted),
    };
    std::fs::write(args.out.join("summary.json"), serde_json::to_string_pretty(&report)?)
        .context("cannot write summary.json")?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    }
    plot(&args.out, &inp, &rows, &video_name, frame_times.guessed())?;
    let realised = draw_realised(&args, &inp, &rows)?;
    if args.json {
        return Ok(());
    }
    print_report(&args.out, &summary, realised);
    Ok(())
}

/// Opens the recording, saying so when its frame times are only guessed.
fn open_video(inp: &Inputs) -> anyhow::Result<VideoFile> {
    let file = VideoFile::open(&inp.video, inp.timestamps.as_deref())?;
    if let FrameTimes::Guessed { fps } = file.frame_times() {
        eprintln!(
            "replay: {} has no frame times; they are guessed from {fps} frames/s (pass --timestamps frame,t_s to give them)",
            inp.video.display()
        );
    }
    Ok(file)
}

/// The frame counter on stderr (`len`: the frames expected, 0 if unknown).
fn progress_bar(len: Option<u64>) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len.unwrap_or(0));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

/// Tracks every frame of `source`, counting them on `bar` and drawing the
/// markers into `annotated` (with `--annotate`).
fn track(
    source: &mut Pipelined,
    cal: &Calibration,
    inp: &Inputs,
    (shaft, lookahead): (Option<&ShaftAngles>, Lookahead),
    bar: &indicatif::ProgressBar,
    mut annotated: Option<&mut Annotated>,
) -> Result<(Vec<Row>, ReplaySummary), ReplayError> {
    let opts = ReplayOptions {
        cutoff_hz: inp.cutoff_hz,
        order: inp.order,
        tether_m: Some(inp.tether_m),
    };
    replay(
        source as &mut dyn FrameSource,
        cal,
        &opts,
        shaft,
        Some(lookahead),
        |frame, track| {
            bar.inc(1);
            if let Some(a) = annotated.as_mut() {
                a.write(frame, track)?;
            }
            Ok::<(), ReplayError>(())
        },
    )
}

/// annotated.avi, opened at the first frame (its size is the frames') and
/// closed when dropped.
struct Annotated {
    path: PathBuf,
    /// Frame rate of the video written [frames/s].
    fps: f64,
    writer: Option<VideoWriter>,
    /// Decodes whole frames to draw on (the tracking decodes only its regions).
    jpeg: Option<JpegDecoder>,
}

impl Annotated {
    /// Nothing is opened yet: the first frame gives the size.
    fn new(path: PathBuf, fps: f64) -> Self {
        Self {
            path,
            fps,
            writer: None,
            jpeg: None,
        }
    }

    /// Appends `frame` with the markers of `track` drawn on it.
    fn write(&mut self, frame: &mut Frame, track: &FrameTrack) -> Result<(), ReplayError> {
        let dec = match self.jpeg.as_mut() {
            Some(d) => d,
            None => self.jpeg.insert(JpegDecoder::new().map_err(TrackError::from)?),
        };
        let frame = frame.image(dec).map_err(TrackError::from)?;
        if self.writer.is_none() {
            let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G')?;
            self.writer = Some(VideoWriter::new(
                self.path.display().to_string(),
                fourcc,
                self.fps,
                Size::new(frame.cols(), frame.rows()),
                true,
            )?);
        }
        if let Some(w) = self.writer.as_mut() {
            w.write(&annotate(frame, track)?)?;
        }
        Ok(())
    }
}

/// Writes tracking.csv to `csv`.
fn write_csv(csv: &Path, rows: &[Row]) -> anyhow::Result<()> {
    write_tracking_csv(
        BufWriter::new(File::create(csv).with_context(|| format!("cannot create {}", csv.display()))?),
        rows,
    )
    .with_context(|| format!("cannot write {}", csv.display()))
}

/// angles.png: the raw and zero-phase angles, in orbits when the run says its period.
fn plot(out: &Path, inp: &Inputs, rows: &[Row], video_name: &str, guessed: bool) -> anyhow::Result<()> {
    let series = AngleSeries {
        orbit_period_s: inp.orbit_period_s,
        t_s: rows.iter().map(|r| r.track.t_s).collect(),
        curves: [
            rows.iter().map(|r| r.raw[0]).collect(),
            rows.iter().map(|r| r.filtered[0]).collect(),
            rows.iter().map(|r| r.raw[1]).collect(),
            rows.iter().map(|r| r.filtered[1]).collect(),
        ],
    };
    plot_angles(
        &out.join("angles.png"),
        &format!(
            "replay of {video_name}{}",
            if guessed { " (frame times guessed)" } else { "" }
        ),
        &series,
    )?;
    Ok(())
}

/// A closed-loop run: the reel as it moved against the plan it started from
/// (profile.png). The number of re-plans in force, if the run had any; only a
/// run directory with an orbit period has them.
fn draw_realised(args: &ReplayArgs, inp: &Inputs, rows: &[Row]) -> anyhow::Result<Option<usize>> {
    let (true, Some(period)) = (args.video.is_dir(), inp.orbit_period_s) else {
        return Ok(None);
    };
    let deg = |v: Option<f64>| v.map_or(f64::NAN, f64::to_degrees);
    let angles = tetherlab::plot::Series {
        label: "camera (zero-phase)".into(),
        t_orbits: rows.iter().map(|r| r.track.t_s / period).collect(),
        l1_over_l: vec![f64::NAN; rows.len()],
        theta1_deg: rows.iter().map(|r| deg(r.filtered[0])).collect(),
        theta2_deg: rows.iter().map(|r| deg(r.filtered[1])).collect(),
        ..Default::default()
    };
    let png = args.out.join("profile.png");
    tetherlab::closed_loop::draw_realised(&args.video, inp.tether_m, period, angles, &png)
}

/// The one-line report (after the closed loop's, if it re-planned).
fn print_report(out: &Path, summary: &ReplaySummary, realised: Option<usize>) {
    if let Some(n) = realised {
        println!(
            "closed loop: {n} re-plans in force; wrote {}/profile.png (realised reel profile against the original)",
            out.display()
        );
    }
    println!(
        "{} frames ({} missing), climber found {:.1} %, subsatellite {:.1} %; wrote {}/tracking.csv, summary.json, angles.png",
        summary.frames_read,
        summary.frames_missing,
        summary.climber_found_pct,
        summary.sub_found_pct,
        out.display()
    );
}
