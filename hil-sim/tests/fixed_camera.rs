//! A camera fixed above the turning, inclined table: the synthetic camera
//! renders through the pose of `calibration/paper-camera-fixed.toml`, and
//! the tracker places the markers on the table from the main shaft's angle
//! (telemetry) or from the table's fiducial, to within a fraction of a pixel.

use hil_sim::camera::{Camera, CameraOptions, MarkerTruth};
use tetherlab::vision::track::Tracker;
use tetherlab::vision::Calibration;

fn calibration() -> Calibration {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../calibration/paper-camera-fixed.toml");
    Calibration::load(std::path::Path::new(path)).expect("valid")
}

/// Markers where a transit takes them (a 0.40 m tether from the reel at
/// 0.70 m), at shaft angles all round.
fn states() -> Vec<MarkerTruth> {
    (0..24)
        .map(|k| {
            let a = f64::from(k) * 0.27;
            let (l1, th1, th2) = (0.05 + 0.013 * f64::from(k), 0.05 * a.sin(), -0.08 * a.cos());
            let c = [0.70 - l1 * th1.cos(), -l1 * th1.sin()];
            MarkerTruth {
                t_s: f64::from(k) / 30.0,
                l1_m: l1,
                theta_rad: [th1, th2],
                climber_m: c,
                sub_m: [c[0] - (0.40 - l1) * th2.cos(), c[1] - (0.40 - l1) * th2.sin()],
                shaft_rad: a,
            }
        })
        .collect()
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

#[test]
fn markers_are_placed_on_the_turning_table_from_telemetry_and_from_the_fiducial() {
    let cal = calibration();
    let camera = Camera::new(&cal, CameraOptions::default());
    let (mut worst_m, mut worst_psi) = (0.0f64, 0.0f64);
    for (k, s) in states().iter().enumerate() {
        // A fresh tracker per frame: each frame is found from scratch, not followed.
        let mut by_telemetry = Tracker::new(&cal, Some(0.40)).expect("tracker");
        let mut by_fiducial = Tracker::new(&cal, Some(0.40)).expect("tracker");
        let img = camera.render(s, k as u64).expect("render");
        let a = by_telemetry
            .track_at(&img, s.t_s, k as u64, Some(s.shaft_rad))
            .expect("track");
        let b = by_fiducial.track(&img, s.t_s, k as u64).expect("track");
        let psi = b
            .psi_rad
            .unwrap_or_else(|| panic!("frame {k}: the fiducial gave no table angle"));
        worst_psi = worst_psi.max(wrap(psi - s.shaft_rad).abs());
        for t in [a, b] {
            for (o, truth) in [(t.climber, s.climber_m), (t.sub, s.sub_m)] {
                let o = o.unwrap_or_else(|| panic!("frame {k} (shaft at {:.2} rad): a marker not found", s.shaft_rad));
                worst_m = worst_m.max((o.x_m - truth[0]).hypot(o.y_m - truth[1]));
            }
        }
        // Without the table angle a fixed camera's markers are found but not placed.
        let mut no_fiducial = cal.clone();
        if let Some(f) = no_fiducial.fixed.as_mut() {
            f.fiducial = None;
        }
        let c = Tracker::new(&no_fiducial, Some(0.40))
            .expect("tracker")
            .track(&img, s.t_s, 0)
            .expect("track");
        assert_eq!(c.angles(cal.table.reel_m), [None, None]);
    }
    // A 1.7 mm pixel: the markers to a fraction of it, the table angle to 0.5 mrad.
    assert!(worst_m < 0.5e-3, "a marker {:.3} mm off", worst_m * 1e3);
    assert!(
        worst_psi < 0.5e-3,
        "the fiducial's table angle {:.3} mrad off",
        worst_psi * 1e3
    );
    eprintln!(
        "fixed camera, 24 table angles all round: markers within {:.3} mm, fiducial's table angle within {:.3} mrad",
        worst_m * 1e3,
        worst_psi * 1e3
    );
}

#[test]
fn the_fixed_mapping_needs_a_pose_and_refuses_a_co_rotating_homography() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../calibration/paper-camera-fixed.toml"
    ))
    .expect("file");
    let no_pose =
        text.split("\n[fixed]\n").next().unwrap_or_default().to_string() + "[markers]\narea_px = [10, 20000]\n";
    let e = Calibration::from_toml_str(&no_pose, "x.toml")
        .expect_err("no pose")
        .to_string();
    assert!(e.contains("`fixed`") && e.contains("calibrate pose"), "{e}");
    let both = text.replace(
        "[table]\n",
        "[table]\npixel_to_table = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
    );
    let e = Calibration::from_toml_str(&both, "x.toml")
        .expect_err("homography")
        .to_string();
    assert!(e.contains("table.pixel_to_table"), "{e}");
}
