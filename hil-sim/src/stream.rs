//! The synthetic camera as a live device: frames of the physics' true state,
//! rendered on the MCU clock at the camera's rate, JPEG-compressed and sent
//! over a Unix socket in the framing of `tetherlab::vision::socket` (each
//! frame carries its exposure time on the MCU clock and, because this is a
//! simulator, the true state it shows).

use std::io::Write;
use std::os::unix::net::UnixListener;
use std::thread::JoinHandle;
use std::time::Duration;

use nalgebra::Vector3;
use opencv::core::Vector;
use opencv::imgcodecs;
use tetherlab::dynamics::Model;
use tetherlab::vision::socket::{encode_header, FrameHeader};

use crate::board::Rng;
use crate::camera::{Camera, MarkerTruth};
use crate::runtime::TruthSource;

/// How the camera streams.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOptions {
    /// Frames per second on the MCU clock.
    pub fps: f64,
    /// Probability that a frame is dropped (never sent: a gap in the frame numbers).
    pub drop_rate: f64,
    /// JPEG quality 0..100.
    pub jpeg_quality: i32,
    /// Seed of the drops.
    pub seed: u64,
    /// MCU clock rate [Hz].
    pub clock_hz: f64,
    /// Main-shaft steps per revolution (where a fixed camera sees the table).
    pub shaft: tetherlab::link::scale::AxisScale,
    /// Frames from MCU time 0 whenever a client connects (a lockstep run:
    /// the same frames in every run), instead of from the clock now.
    pub from_zero: bool,
}

/// A frame this far behind the MCU clock is dropped in real time [s].
const LATE_FRAME_S: f64 = 0.1;

/// Serves one client at a time on `listener` until the process ends.
pub fn serve(
    listener: UnixListener,
    camera: Camera,
    model: Model,
    truth: TruthSource,
    opts: StreamOptions,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new().name("camera".into()).spawn(move || {
        let mut rng = Rng(opts.seed.max(1) ^ 0x9e37_79b9);
        for conn in listener.incoming() {
            let Ok(mut conn) = conn else { continue };
            let now_s = truth.mcu_now() as f64 / opts.clock_hz;
            let mut k = if opts.from_zero {
                0
            } else {
                (now_s * opts.fps).ceil() as u64
            };
            if opts.from_zero {
                rng = Rng(opts.seed.max(1) ^ 0x9e37_79b9);
            }
            loop {
                let t_s = k as f64 / opts.fps;
                let state = loop {
                    match truth.at(t_s) {
                        Some(s) => break s,
                        None => std::thread::sleep(Duration::from_micros(500)),
                    }
                };
                let index = k;
                k += 1;
                if rng.uniform() < opts.drop_rate {
                    continue;
                }
                // A real camera never falls behind its own clock: a frame this late
                // (the simulator starved of CPU) is dropped, as a camera drops one, and
                // the host sees the gap. A lockstep run keeps every frame.
                let behind_s = truth.mcu_now() as f64 / opts.clock_hz - t_s;
                if !opts.from_zero && behind_s > LATE_FRAME_S {
                    continue;
                }
                let shaft_rad = truth.shaft_rad_at(t_s, &opts.shaft, opts.clock_hz);
                let markers = markers(&model, &state, t_s, shaft_rad);
                let Ok(jpeg) = render_jpeg(&camera, &markers, index, opts.jpeg_quality) else {
                    break;
                };
                let header = encode_header(&FrameHeader {
                    index,
                    t_s,
                    truth: Some(camera.truth(&markers)),
                    len: jpeg.len() as u32,
                });
                if conn.write_all(&header).and_then(|()| conn.write_all(&jpeg)).is_err() {
                    break; // the client went away: wait for the next one
                }
            }
        }
    })
}

/// Where the two markers are on the table [m] in the true state `s` at
/// `t_s`, with the main shaft at `shaft_rad`.
pub(crate) fn markers(model: &Model, s: &crate::physics::Truth, t_s: f64, shaft_rad: f64) -> MarkerTruth {
    let d = model.displacements(&Vector3::new(s.theta1_rad, s.theta2_rad, s.l1_m));
    MarkerTruth {
        t_s,
        l1_m: s.l1_m,
        theta_rad: [s.theta1_rad, s.theta2_rad],
        climber_m: [model.r_m + d[0].x, d[0].y],
        sub_m: [model.r_m + d[1].x, d[1].y],
        shaft_rad,
    }
}

/// Frame `index` as the simulated camera sends it: JPEG at `quality`, with
/// restart markers every few MCUs ([`encode_jpeg`]).
pub fn render_jpeg(camera: &Camera, m: &MarkerTruth, index: u64, quality: i32) -> opencv::Result<Vec<u8>> {
    let img = camera.render(m, index)?;
    encode_jpeg(&img, quality, true)
}

/// The simulated camera's restart interval [MCUs] for rows of
/// `mcus_per_row`: the largest divisor of the row up to 4 (64 px at 4:2:0),
/// so each row holds whole intervals.
pub fn restart_interval(mcus_per_row: i32) -> i32 {
    (1..=4).rev().find(|k| mcus_per_row % k == 0).unwrap_or(1)
}

/// `img` as JPEG at `quality` (4:2:0); with `restarts`, a restart marker
/// every [`restart_interval`] MCUs, as hardware encoders that code several
/// stripes at once write (the tracker then decodes a marker's region from
/// the intervals that hold it, and nothing else); without, none.
pub fn encode_jpeg(img: &opencv::core::Mat, quality: i32, restarts: bool) -> opencv::Result<Vec<u8>> {
    use opencv::prelude::MatTraitConst;
    let interval = if restarts {
        restart_interval((img.cols() + 15) / 16)
    } else {
        0
    };
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[
        imgcodecs::IMWRITE_JPEG_QUALITY,
        quality,
        imgcodecs::IMWRITE_JPEG_RST_INTERVAL,
        interval,
    ]);
    imgcodecs::imencode(".jpg", img, &mut buf, &params)?;
    Ok(buf.as_slice().to_vec())
}
