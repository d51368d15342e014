//! The zero-phase filter against SciPy (golden data from
//! `tests/data/gen_filter_golden.py`), its gap handling, and the live estimator.

use serde::Deserialize;
use tetherlab::filter::{FilterError, LiveEstimator, LowPass};

#[derive(Deserialize)]
struct Golden {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    order: usize,
    cutoff_hz: f64,
    fs_hz: f64,
    x: Vec<f64>,
    y: Vec<f64>,
}

fn golden() -> Vec<Case> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/filter_golden.json"))
        .expect("golden data");
    serde_json::from_str::<Golden>(&text).expect("json").cases
}

#[test]
fn matches_scipy_sosfiltfilt_to_1e_9() {
    let cases = golden();
    assert_eq!(cases.len(), 6);
    for c in cases {
        let f = LowPass::butterworth(c.order, c.cutoff_hz, c.fs_hz).expect("design");
        let y = f.filtfilt(&c.x).expect("long enough");
        let worst = y.iter().zip(&c.y).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(
            worst < 1e-9,
            "order {} cutoff {} fs {} n {}: max difference {worst:e}",
            c.order,
            c.cutoff_hz,
            c.fs_hz,
            c.x.len()
        );
    }
}

#[test]
fn too_short_input_is_an_error_not_a_panic() {
    let f = LowPass::butterworth(4, 2.5, 60.0).expect("design");
    assert_eq!(f.pad_len(), 15, "scipy: 3 * (2 * 2 sections + 1)");
    assert_eq!(f.filtfilt(&[0.0; 15]), Err(FilterError::TooShort { len: 15, pad: 15 }));
    assert!(f.filtfilt(&[0.0; 16]).is_ok());
}

#[test]
fn bad_designs_are_rejected() {
    assert!(LowPass::butterworth(0, 1.0, 60.0).is_err());
    assert!(LowPass::butterworth(4, 30.0, 60.0).is_err(), "cutoff at Nyquist");
    assert!(LowPass::butterworth(4, -1.0, 60.0).is_err());
    assert!(LowPass::butterworth(4, 1.0, 0.0).is_err());
}

#[test]
fn each_gap_free_run_is_filtered_on_its_own_and_short_runs_are_left_unfiltered() {
    let c = &golden()[0];
    let f = LowPass::butterworth(c.order, c.cutoff_hz, c.fs_hz).expect("design");
    let mut x: Vec<Option<f64>> = c.x.iter().copied().map(Some).collect();
    // A gap of 10 samples, a NaN, and a short island of 5 samples.
    for v in &mut x[200..210] {
        *v = None;
    }
    x[400] = Some(f64::NAN);
    for v in &mut x[300..305] {
        *v = None;
    }
    for v in &mut x[310..315] {
        *v = None;
    }
    let out = f.filter_gappy(&x);
    let alone = |a: usize, b: usize| f.filtfilt(&c.x[a..b]).expect("run long enough");
    for (a, b) in [(0, 200), (210, 300), (315, 400), (401, 600)] {
        let want = alone(a, b);
        for (k, w) in (a..b).zip(want) {
            assert!(
                out.filtered[k] && (out.values[k].expect("filtered") - w).abs() < 1e-15,
                "sample {k}"
            );
        }
    }
    for k in (200..210).chain(300..315).chain(400..401) {
        assert!(
            !out.filtered[k] && out.values[k].is_none(),
            "sample {k} must stay empty"
        );
    }
    // 305..310 is a 5-sample island: too short, so unfiltered and empty, never invented.
    assert!((305..310).all(|k| !out.filtered[k] && out.values[k].is_none()));
}

#[test]
fn live_estimator_is_causal_tracks_a_swing_and_coasts_through_gaps() {
    let mut est = LiveEstimator::new(1.0, 1e-6);
    let mut worst: f64 = 0.0;
    for k in 0..600 {
        let t = f64::from(k) / 60.0;
        let truth = 0.1 * (2.0 * std::f64::consts::PI * 0.3 * t).sin();
        let noise = 1e-3 * ((k * 7919 % 1000) as f64 / 500.0 - 1.0);
        let z = if (300..306).contains(&k) {
            None
        } else {
            Some(truth + noise)
        };
        let e = est.update(t, z).expect("initialised");
        if k > 30 {
            worst = worst.max((e - truth).abs());
        }
    }
    assert!(worst < 5e-3, "live estimate off by {worst}");
}
