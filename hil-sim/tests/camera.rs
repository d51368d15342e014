//! Synthetic recordings with known truth through the tracker and replay:
//! lens distortion, a tilted (perspective) camera, noise, blur, a distractor,
//! an occlusion and dropped frames.

use hil_sim::camera::{Camera, CameraOptions, MarkerTruth};
use nalgebra::Vector3;
use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::profile::{ConstantSpeed, Direction};
use tetherlab::simulate::{simulate, SimOptions};
use tetherlab::vision::replay::{replay, ReplayOptions};
use tetherlab::vision::source::VideoFile;
use tetherlab::vision::Calibration;

const FPS: f64 = 30.0;

fn calibration() -> Calibration {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../calibration/example.toml")).expect("example");
    let mut cal = Calibration::from_toml_str(&text, "example.toml").expect("valid");
    // Tilt the camera: a perspective homography instead of the example's affine one.
    if let Some(m) = cal.table.pixel_to_table.as_mut() {
        m[2] = [2e-5, -1.5e-5, 1.0];
    }
    cal
}

/// A constant-speed descent on the paper's rig, sampled at the frame rate, as table positions and angles.
fn truth() -> (Vec<MarkerTruth>, Vec<(f64, f64)>) {
    let model = Model::new(&ModelParams::preset("rig-paper").expect("preset"));
    let (a, b) = Direction::Descent.endpoints_m(model.l_m, model.e_m);
    let tf = 3.0;
    let p = ConstantSpeed {
        l1_start_m: a,
        l1_end_m: b,
        duration_s: tf,
        ramp_mps2: None,
    };
    let traj = simulate(
        &model,
        &p,
        &SimOptions {
            samples: (tf * FPS) as usize + 1,
            ..SimOptions::default()
        },
    )
    .expect("integrates");
    let mut states = Vec::new();
    let mut angles = Vec::new();
    for s in &traj.samples {
        let d = model.displacements(&Vector3::new(s.angles[0], s.angles[1], s.profile.l1_m));
        states.push(MarkerTruth {
            t_s: s.t_s,
            l1_m: s.profile.l1_m,
            theta_rad: [s.angles[0], s.angles[1]],
            climber_m: [model.r_m + d[0].x, d[0].y],
            sub_m: [model.r_m + d[1].x, d[1].y],
            shaft_rad: 0.0,
        });
        angles.push((s.angles[0], s.angles[1]));
    }
    (states, angles)
}

#[test]
fn replay_recovers_angles_within_3_mrad_and_flags_every_gap() {
    let cal = calibration();
    let (states, angles) = truth();
    let opts = CameraOptions {
        distractors: vec![([0.52, 0.15], 0.0015), ([0.30, -0.18], 0.010)],
        occlusions: vec![(1.0, 1.3, 0)],
        dropped: vec![40, 41, 70],
        ..CameraOptions::default()
    };
    let camera = Camera::new(&cal, opts.clone());
    // The projection is consistent with the calibration the tracker uses.
    let p = camera.project([0.5, 0.05]);
    let back = tetherlab::vision::track::Tracker::new(&cal, None)
        .expect("tracker")
        .to_table(p[0], p[1])
        .expect("undistort");
    assert!(
        (back[0] - 0.5).abs() < 1e-6 && (back[1] - 0.05).abs() < 1e-6,
        "{back:?}"
    );

    let dir = tempfile::tempdir().expect("tempdir");
    camera.write_recording(dir.path(), &states, FPS).expect("recording");
    let mut source =
        VideoFile::open(&dir.path().join("video.avi"), None).expect("opens, with frame_times.csv beside it");
    let ro = ReplayOptions {
        cutoff_hz: 3.0,
        order: 4,
        tether_m: Some(0.40),
    };
    let (rows, summary) = replay(&mut source, &cal, &ro, None, None, |_, _| Ok(())).expect("replays");

    assert_eq!(summary.frames_read as usize, states.len() - 3);
    assert_eq!(summary.frames_missing, 3);
    assert_eq!(summary.gaps, vec![(39, 2), (69, 1)]);
    let (mut se, mut n) = (0.0, 0);
    for r in &rows {
        let k = r.track.frame as usize;
        let occluded = opts
            .occlusions
            .iter()
            .any(|&(a, b, _)| states[k].t_s >= a && states[k].t_s <= b);
        if occluded {
            assert!(
                r.track.climber.is_none() && r.raw == [None, None],
                "frame {k}: the occluded climber must not be invented"
            );
            continue;
        }
        let c = r.track.climber.unwrap_or_else(|| panic!("frame {k}: climber lost"));
        let s = r.track.sub.unwrap_or_else(|| panic!("frame {k}: subsatellite lost"));
        let (tc, ts) = (states[k].climber_m, states[k].sub_m);
        assert!(
            (c.x_m - tc[0]).hypot(c.y_m - tc[1]) < 0.003,
            "frame {k}: climber identity/position {:?} vs {tc:?}",
            (c.x_m, c.y_m)
        );
        assert!(
            (s.x_m - ts[0]).hypot(s.y_m - ts[1]) < 0.003,
            "frame {k}: subsatellite identity/position"
        );
        let [Some(a1), Some(a2)] = r.raw else {
            panic!("frame {k}: both found, yet {:?}", r.raw)
        };
        se += (a1 - angles[k].0).powi(2) + (a2 - angles[k].1).powi(2);
        n += 2;
    }
    let rms = (se / f64::from(n)).sqrt();
    assert!(n > 120, "{n} angle samples compared");
    assert!(rms <= 3e-3, "raw angle RMS error {rms:e} rad");
    eprintln!(
        "synthetic replay: raw angle RMS error {:.2} mrad over {} visible frames",
        1e3 * rms,
        n / 2
    );
}

/// Issue 23: a marker hidden behind the other puck, or leaving its search
/// region (a jump of the subsatellite of about 60 px between two frames, out
/// of its 40 px window), is found again the very frame it reappears, read as
/// `tetherlab replay` reads (regions decoded ahead on two threads).
#[test]
fn a_marker_lost_or_leaving_its_region_is_found_the_frame_it_reappears() {
    use tetherlab::vision::pipeline::{Backlog, Pipelined};
    use tetherlab::vision::track::Lookahead;
    let cal = calibration();
    let (mut states, _) = truth();
    // From frame 60 on, tether 2 swings 0.25 rad further round the climber.
    for s in states.iter_mut().skip(60) {
        let (c, sub) = (s.climber_m, s.sub_m);
        let (dx, dy) = (sub[0] - c[0], sub[1] - c[1]);
        let (sn, cs) = 0.25f64.sin_cos();
        s.sub_m = [c[0] + cs * dx - sn * dy, c[1] + sn * dx + cs * dy];
    }
    let jump_px = {
        let cam = Camera::new(&cal, CameraOptions::default());
        let (a, b) = (cam.project(states[59].sub_m), cam.project(states[60].sub_m));
        (a[0] - b[0]).hypot(a[1] - b[1])
    };
    assert!(
        (45.0..75.0).contains(&jump_px),
        "the jump leaves the 40 px window, not the 75 px gate: {jump_px} px"
    );
    let opts = CameraOptions {
        occlusions: vec![(1.0, 1.3, 0)],
        ..CameraOptions::default()
    };
    let camera = Camera::new(&cal, opts.clone());
    let dir = tempfile::tempdir().expect("tempdir");
    camera.write_recording(dir.path(), &states, FPS).expect("recording");
    let lookahead = Lookahead::new();
    let file = VideoFile::open(&dir.path().join("video.avi"), None).expect("opens");
    let mut source = Pipelined::wrap(file, 4, 2, Backlog::Block, Some(lookahead.clone())).expect("pipe");
    let ro = ReplayOptions {
        cutoff_hz: 3.0,
        order: 4,
        tether_m: Some(0.40),
    };
    let (rows, _) = replay(&mut source, &cal, &ro, None, Some(lookahead), |_, _| Ok(())).expect("replays");
    assert_eq!(rows.len(), states.len());
    for r in &rows {
        let k = r.track.frame as usize;
        let hidden = states[k].t_s >= 1.0 && states[k].t_s <= 1.3;
        let near = |o: Option<tetherlab::vision::track::Observation>, m: [f64; 2], what: &str| {
            let o = o.unwrap_or_else(|| panic!("frame {k}: the {what} is in view yet not found"));
            assert!(
                (o.x_m - m[0]).hypot(o.y_m - m[1]) < 0.003,
                "frame {k}: the {what} is elsewhere"
            );
        };
        if hidden {
            assert!(
                r.track.climber.is_none(),
                "frame {k}: the hidden climber must not be invented"
            );
        } else {
            near(r.track.climber, states[k].climber_m, "climber");
        }
        near(r.track.sub, states[k].sub_m, "subsatellite");
    }
}
