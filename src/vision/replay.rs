//! Offline replay: frames -> tracking -> raw angles -> zero-phase filtered
//! angles, with gaps (lost markers, dropped frames) kept as gaps.

use std::io::Write;

use opencv::core::{Mat, Point, Scalar};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Serialize;

use super::calibration::Calibration;
use super::fixed::ShaftAngles;
use super::source::{Frame, FrameSource, SourceError};
use super::track::{FrameTrack, Lookahead, Tracker};
use crate::filter::LowPass;

/// Replay settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// Low-pass cutoff [Hz].
    pub cutoff_hz: f64,
    /// Butterworth order (applied forward and backward).
    pub order: usize,
    /// Total tether length [m], to pick the markers among distractors.
    pub tether_m: Option<f64>,
}

/// What `summary.json` says.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReplaySummary {
    /// Frames decoded.
    pub frames_read: u64,
    /// Frames missing from the recording (from frame numbers or times).
    pub frames_missing: u64,
    /// Gaps in the frame sequence `[after_frame, missing_count]`.
    pub gaps: Vec<(u64, u64)>,
    /// Climber found [% of frames read].
    pub climber_found_pct: f64,
    /// Subsatellite found [%].
    pub sub_found_pct: f64,
    /// Samples with filtered angles.
    pub filtered_samples: usize,
    /// Largest |th1|, |th2| filtered [rad].
    pub theta_peak_rad: [Option<f64>; 2],
    /// Last filtered th1, th2 [rad].
    pub theta_final_rad: [Option<f64>; 2],
    /// Filter: order, cutoff and sample rate.
    pub filter_order: usize,
    /// Cutoff [Hz].
    pub filter_cutoff_hz: f64,
    /// Sample rate used [Hz] (median frame spacing).
    pub sample_rate_hz: f64,
}

/// One output row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Tracking of the frame.
    pub track: FrameTrack,
    /// Raw th1, th2 [rad] ([`FrameTrack::angles`]: th1 needs only the climber).
    pub raw: [Option<f64>; 2],
    /// Filtered angles.
    pub filtered: [Option<f64>; 2],
}

/// Replay failures.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// Reading frames failed.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// OpenCV failed on a frame.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// A frame could not be tracked (its JPEG did not decode, or OpenCV failed).
    #[error("tracking: {0}")]
    Track(#[from] super::track::TrackError),
    /// The recording does not match the calibration.
    #[error("frame {frame} is {w}x{h} px but the calibration says camera.width_px x camera.height_px = {cw}x{ch}")]
    Size {
        /// Frame number.
        frame: u64,
        /// Width found.
        w: i32,
        /// Height found.
        h: i32,
        /// Calibrated width.
        cw: u32,
        /// Calibrated height.
        ch: u32,
    },
    /// No frame at all.
    #[error("the recording has no frames")]
    Empty,
    /// A fixed camera needs each frame's table angle.
    #[error("calibration camera.mounting = \"fixed\" needs each frame's table angle: replay the run directory (its telemetry.csv gives it), or give the calibration a [fixed.fiducial] marker")]
    FixedMounting,
    /// The filter could not be designed.
    #[error(transparent)]
    Filter(#[from] crate::filter::FilterError),
}

/// Tracks every frame of `source`, then filters. `on_frame` sees each frame
/// and its tracking (for progress bars and annotated video). A fixed
/// camera's table angle comes from `shaft` (a run's telemetry) when given,
/// else from its fiducial. The tracker publishes its states to `lookahead`
/// (the one the source's readers decode ahead with, [`super::pipeline`]).
pub fn replay(
    source: &mut dyn FrameSource,
    cal: &Calibration,
    opts: &ReplayOptions,
    shaft: Option<&ShaftAngles>,
    lookahead: Option<Lookahead>,
    mut on_frame: impl FnMut(&mut Frame, &FrameTrack) -> Result<(), ReplayError>,
) -> Result<(Vec<Row>, ReplaySummary), ReplayError> {
    let fixed = cal.fixed.as_ref();
    if fixed.is_some() && shaft.is_none() && fixed.and_then(|f| f.fiducial.as_ref()).is_none() {
        return Err(ReplayError::FixedMounting);
    }
    let mut tracker = Tracker::new(cal, opts.tether_m)?;
    if let Some(l) = lookahead {
        tracker.publish_to(l);
    }
    let mut tracks = Vec::new();
    while let Some(mut f) = source.next_frame()? {
        let (w, h) = f.pixels.size();
        if w != cal.camera.width_px as i32 || h != cal.camera.height_px as i32 {
            return Err(ReplayError::Size {
                frame: f.index,
                w,
                h,
                cw: cal.camera.width_px,
                ch: cal.camera.height_px,
            });
        }
        let shaft_rad = fixed.and(shaft).and_then(|s| s.at(f.t_s));
        let t = tracker.track_pixels(&mut f.pixels, f.t_s, f.index, shaft_rad)?;
        on_frame(&mut f, &t)?;
        tracks.push(t);
    }
    filter_tracks(tracks, cal, opts)
}

/// The zero-phase half of [`replay`]: gaps from frame numbers and times,
/// raw angles, and the filter run over each gap-free stretch.
pub fn filter_tracks(
    tracks: Vec<FrameTrack>,
    cal: &Calibration,
    opts: &ReplayOptions,
) -> Result<(Vec<Row>, ReplaySummary), ReplayError> {
    if tracks.is_empty() {
        return Err(ReplayError::Empty);
    }
    // Frame spacing: the median interval; a jump in frame numbers is a gap.
    let mut dts: Vec<f64> = tracks
        .windows(2)
        .map(|w| (w[1].t_s - w[0].t_s) / (w[1].frame - w[0].frame).max(1) as f64)
        .collect();
    dts.sort_by(f64::total_cmp);
    let dt = dts.get(dts.len() / 2).copied().unwrap_or(1.0 / 30.0).max(1e-9);
    let mut gaps = Vec::new();
    for w in tracks.windows(2) {
        // Saturating: frames out of order or closer than the spacing are no gap.
        let by_number = w[1].frame.saturating_sub(w[0].frame).saturating_sub(1);
        let by_time = (((w[1].t_s - w[0].t_s) / dt).round() as u64).saturating_sub(1);
        let missing = by_number.max(by_time);
        if missing > 0 {
            gaps.push((w[0].frame, missing));
        }
    }
    // A uniform series with None for missing frames, so runs split at every gap.
    // (index into tracks, raw angles); (None, [None, None]) for a missing frame.
    type Sample = (Option<usize>, [Option<f64>; 2]);
    let mut series: Vec<Sample> = Vec::new();
    for (k, t) in tracks.iter().enumerate() {
        if k > 0 {
            if let Some(&(_, m)) = gaps.iter().find(|g| g.0 == tracks[k - 1].frame) {
                series.extend((0..m).map(|_| (None, [None, None])));
            }
        }
        series.push((Some(k), t.angles(cal.table.reel_m)));
    }
    let filter = LowPass::butterworth(opts.order, opts.cutoff_hz, 1.0 / dt)?;
    let out1 = filter.filter_gappy(&series.iter().map(|s| s.1[0]).collect::<Vec<_>>());
    let out2 = filter.filter_gappy(&series.iter().map(|s| s.1[1]).collect::<Vec<_>>());
    let mut rows = Vec::with_capacity(tracks.len());
    for (i, s) in series.iter().enumerate() {
        if let Some(k) = s.0 {
            rows.push(Row {
                track: tracks[k],
                raw: s.1,
                filtered: [out1.values[i], out2.values[i]],
            });
        }
    }
    let n = tracks.len() as f64;
    let peak = |j: usize| {
        rows.iter()
            .filter_map(|r| r.filtered[j])
            .map(f64::abs)
            .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))))
    };
    let last = |j: usize| rows.iter().rev().find_map(|r| r.filtered[j]);
    let summary = ReplaySummary {
        frames_read: tracks.len() as u64,
        frames_missing: gaps.iter().map(|g| g.1).sum(),
        gaps,
        climber_found_pct: 100.0 * tracks.iter().filter(|t| t.climber.is_some()).count() as f64 / n,
        sub_found_pct: 100.0 * tracks.iter().filter(|t| t.sub.is_some()).count() as f64 / n,
        filtered_samples: rows.iter().filter(|r| r.filtered[0].is_some()).count(),
        theta_peak_rad: [peak(0), peak(1)],
        theta_final_rad: [last(0), last(1)],
        filter_order: opts.order,
        filter_cutoff_hz: opts.cutoff_hz,
        sample_rate_hz: 1.0 / dt,
    };
    Ok((rows, summary))
}

/// Writes `tracking.csv` ([`crate::csv_rows::run::TrackingRow`]: empty
/// cells where unknown).
pub fn write_tracking_csv(out: impl Write, rows: &[Row]) -> std::io::Result<()> {
    crate::csv_rows::write_all(out, rows.iter().map(crate::csv_rows::run::TrackingRow::from))
}

/// Draws the tracked markers and their identities on a copy of `frame`.
pub fn annotate(frame: &Mat, t: &FrameTrack) -> opencv::Result<Mat> {
    let mut img = frame.try_clone()?;
    for (obs, name, color) in [
        (t.climber, "climber", Scalar::new(255.0, 255.0, 0.0, 0.0)),
        (t.sub, "sub", Scalar::new(0.0, 255.0, 0.0, 0.0)),
    ] {
        if let Some(o) = obs {
            let c = Point::new(o.u_px.round() as i32, o.v_px.round() as i32);
            imgproc::circle(&mut img, c, 14, color, 2, imgproc::LINE_AA, 0)?;
            imgproc::put_text(
                &mut img,
                name,
                Point::new(c.x + 16, c.y - 16),
                imgproc::FONT_HERSHEY_SIMPLEX,
                0.6,
                color,
                1,
                imgproc::LINE_AA,
                false,
            )?;
        }
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::track::Observation;

    const OPTS: ReplayOptions = ReplayOptions {
        cutoff_hz: 5.0,
        order: 4,
        tether_m: None,
    };

    /// A 64x48 co-rotating camera whose pixels are table metres.
    fn identity_calibration() -> Calibration {
        Calibration::from_toml_str(
            "[camera]\nmounting = \"co-rotating\"\nwidth_px = 64\nheight_px = 48\n[table]\npixel_to_table = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\nreel_m = [0.70, 0.0]\n",
            "test",
        )
        .expect("calibration")
    }

    fn at(x_m: f64, y_m: f64) -> Observation {
        Observation {
            u_px: 0.0,
            v_px: 0.0,
            x_m,
            y_m,
            area_px: 100.0,
        }
    }

    #[test]
    fn theta1_is_reported_while_the_subsatellite_is_hidden_and_theta2_is_not() {
        let cal = identity_calibration();
        // th1 = 0.05 sin(t), the climber 0.2 m from the reel; the subsatellite
        // hidden from frame 100 to 149.
        let tracks: Vec<FrameTrack> = (0..300u32)
            .map(|k| {
                let t = f64::from(k) / 60.0;
                let th1 = 0.05 * t.sin();
                let c = (0.70 - 0.2 * th1.cos(), -0.2 * th1.sin());
                FrameTrack {
                    t_s: t,
                    frame: u64::from(k),
                    climber: Some(at(c.0, c.1)),
                    sub: (!(100..150).contains(&k)).then(|| at(c.0 - 0.15, c.1)),
                    psi_rad: None,
                }
            })
            .collect();
        let opts = OPTS;
        let (rows, _) = filter_tracks(tracks, &cal, &opts).expect("filters");
        for r in &rows {
            let want = 0.05 * r.track.t_s.sin();
            let th1 = r.raw[0].expect("th1 whenever the climber is found");
            assert!((th1 - want).abs() < 1e-12, "frame {}", r.track.frame);
            let filtered = r.filtered[0].expect("filtered th1 all along");
            assert!(
                (filtered - want).abs() < 2e-3,
                "frame {}: {filtered} vs {want}",
                r.track.frame
            );
            let hidden = (100..150).contains(&r.track.frame);
            assert_eq!(
                r.raw[1].is_none(),
                hidden,
                "frame {}: th2 only with both markers",
                r.track.frame
            );
            assert_eq!(r.filtered[1].is_none(), hidden, "frame {}", r.track.frame);
        }
    }

    #[test]
    fn frames_closer_than_their_spacing_or_out_of_order_are_no_gap() {
        let cal = identity_calibration();
        // Frame 6 stamped a microsecond after frame 5 (handed on late by a
        // busy reader), frame 9's number before frame 8's; a real gap after 12.
        let t_of = |k: u64| match k {
            6 => 5.0 / 60.0 + 1e-6,
            _ => k as f64 / 60.0,
        };
        let frames: Vec<u64> = (0..13).chain([9, 16, 17, 18]).collect();
        let tracks: Vec<FrameTrack> = frames
            .iter()
            .map(|&k| FrameTrack {
                t_s: t_of(k),
                frame: k,
                climber: Some(at(0.5, 0.0)),
                sub: Some(at(0.35, 0.0)),
                psi_rad: None,
            })
            .collect();
        let opts = OPTS;
        let (_, summary) = filter_tracks(tracks, &cal, &opts).expect("filters");
        // No gap wraps round to 2^64 frames (which allocated a series of them):
        // 5 -> 6 is none, 6 -> 7 spans two periods by time (one missing), 9 -> 16 six.
        assert_eq!(summary.gaps, vec![(6, 1), (9, 6)]);
    }
}
