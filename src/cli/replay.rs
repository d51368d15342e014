//! `tetherlab replay`: a camera recording into angle time series.

use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use opencv::core::Size;
use opencv::prelude::*;
use opencv::videoio::VideoWriter;

use tetherlab::plot::{plot_angles, AngleSeries};
use tetherlab::vision::pipeline::{self, Backlog, Pipelined};
use tetherlab::vision::replay::{annotate, replay, write_tracking_csv, ReplayError, ReplayOptions};
use tetherlab::vision::source::{FrameSource, VideoFile};
use tetherlab::vision::Calibration;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// Recording: any file OpenCV reads (MJPG AVI, MP4) or an image sequence like `img_%04d.png`.
    video: PathBuf,
    /// Calibration file (schema: calibration/README.md).
    #[arg(long)]
    calibration: PathBuf,
    /// Frame times CSV `frame,t_s` (default: frame_times.csv beside the video, else the container).
    #[arg(long)]
    timestamps: Option<PathBuf>,
    /// Low-pass cutoff of the zero-phase filter [Hz].
    #[arg(long, default_value_t = 2.0)]
    cutoff_hz: f64,
    /// Butterworth order.
    #[arg(long, default_value_t = 4)]
    order: usize,
    /// Total tether length [m], to pick the markers among distractors (default: the paper's rig, 0.40 m).
    #[arg(long, default_value_t = 0.40)]
    tether_m: f64,
    /// Also write annotated.avi with the detected markers drawn.
    #[arg(long)]
    annotate: bool,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let cal = Calibration::load(&args.calibration)?;
    let file = VideoFile::open(&args.video, args.timestamps.as_deref())?;
    let fps = file.fps().max(1.0);
    // Decode on a thread of its own beside the tracking; a recording drops nothing.
    let mut source = Pipelined::wrap(file, 4, pipeline::one_per_core(), Backlog::Block)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let bar = indicatif::ProgressBar::new(source.len_hint().unwrap_or(0));
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {per_sec} eta {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut writer: Option<VideoWriter> = None;
    let annotated = args.out.join("annotated.avi");
    let opts = ReplayOptions {
        cutoff_hz: args.cutoff_hz,
        order: args.order,
        tether_m: Some(args.tether_m),
    };
    let video_name = args.video.display().to_string();
    let result = replay(&mut source as &mut dyn FrameSource, &cal, &opts, |frame, track| {
        bar.inc(1);
        if args.annotate {
            if writer.is_none() {
                let fourcc = VideoWriter::fourcc('M', 'J', 'P', 'G')?;
                writer = Some(VideoWriter::new(
                    annotated.display().to_string(),
                    fourcc,
                    fps,
                    Size::new(frame.cols(), frame.rows()),
                    true,
                )?);
            }
            if let Some(w) = writer.as_mut() {
                w.write(&annotate(frame, track)?)?;
            }
        }
        Ok::<(), ReplayError>(())
    });
    bar.finish_and_clear();
    let (rows, summary) = result.with_context(|| format!("replay of {video_name} failed; no tracking.csv written"))?;
    let csv = args.out.join("tracking.csv");
    write_tracking_csv(
        BufWriter::new(File::create(&csv).with_context(|| format!("cannot create {}", csv.display()))?),
        &rows,
    )
    .with_context(|| format!("cannot write {}", csv.display()))?;
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(args.out.join("summary.json"), &json).context("cannot write summary.json")?;
    let series = AngleSeries {
        t_s: rows.iter().map(|r| r.track.t_s).collect(),
        curves: [
            rows.iter().map(|r| r.raw[0]).collect(),
            rows.iter().map(|r| r.filtered[0]).collect(),
            rows.iter().map(|r| r.raw[1]).collect(),
            rows.iter().map(|r| r.filtered[1]).collect(),
        ],
    };
    plot_angles(
        &args.out.join("angles.png"),
        &format!("replay of {video_name}"),
        &series,
    )?;
    println!(
        "{} frames ({} missing), climber found {:.1} %, subsatellite {:.1} %; wrote {}/tracking.csv, summary.json, angles.png",
        summary.frames_read,
        summary.frames_missing,
        summary.climber_found_pct,
        summary.sub_found_pct,
        args.out.display()
    );
    Ok(())
}
