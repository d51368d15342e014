//! The fixed-state vectors of `shared/data/physics_test_vectors.json`
//! (copied to `tests/data/`), computed by the reference derivation, must be
//! reproduced to a relative 1e-10.

use nalgebra::Vector3;
use serde::Deserialize;
use tetherlab::dynamics::{Model, ModelParams, OrbitParams, RigParams, State};

#[derive(Deserialize)]
struct File {
    cases: Vec<Case>,
}

#[derive(Deserialize)]
#[allow(non_snake_case)]
struct Case {
    model: String,
    c: f64,
    phi_deg: f64,
    q: [f64; 3],
    qd: [f64; 3],
    L1dd: f64,
    M: [[f64; 3]; 3],
    f: [f64; 3],
    th1dd: f64,
    th2dd: f64,
    T: f64,
    T2: f64,
    h: f64,
}

fn cases() -> Vec<Case> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/physics_test_vectors.json"
    ))
    .expect("test vectors present");
    serde_json::from_str::<File>(&text).expect("valid JSON").cases
}

fn model_for(case: &Case) -> Model {
    let params = match case.model.as_str() {
        "orbit" => ModelParams::Orbit(OrbitParams::default()),
        "rig" => {
            let mut p = RigParams {
                phi_deg: case.phi_deg,
                ..RigParams::default()
            };
            // The vectors give c itself; set zeta so that c matches.
            p.damping_ratio = case.c / (2.0 * (p.g_mps2 * p.phi_deg.to_radians().sin() / p.l_m).sqrt());
            ModelParams::Rig(p)
        }
        other => panic!("unknown model {other}"),
    };
    let m = Model::new(&params);
    assert!(
        (m.c_per_s - case.c).abs() <= 1e-15 * case.c.max(1.0),
        "drag {} vs {}",
        m.c_per_s,
        case.c
    );
    m
}

/// |got - want| <= 1e-10 * scale, where scale is the size of the quantity's
/// natural magnitude (the largest entry of its group), so exact zeros pass.
fn close(what: &str, got: f64, want: f64, scale: f64) {
    let tol = 1e-10 * scale.abs().max(f64::MIN_POSITIVE);
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:e}, want {want:e} (tol {tol:e})"
    );
}

#[test]
fn mass_matrix_nonlinear_vector_accelerations_tensions_and_jacobi_match() {
    let cases = cases();
    assert_eq!(cases.len(), 9);
    for (k, case) in cases.iter().enumerate() {
        let model = model_for(case);
        let s = State {
            q: Vector3::from(case.q),
            qd: Vector3::from(case.qd),
        };
        let tag = format!("case {k} ({}, c = {})", case.model, case.c);

        let m = model.mass_matrix(&s.q);
        let m_scale = case.M.iter().flatten().fold(0.0_f64, |a, &b| a.max(b.abs()));
        for i in 0..3 {
            for j in 0..3 {
                // Each entry against its own magnitude, or the row/col scale for zeros.
                let scale = case.M[i][j].abs().max(1e-12 * m_scale);
                close(
                    &format!("{tag} M[{i}][{j}]"),
                    m[(i, j)],
                    case.M[i][j],
                    scale.max((case.M[i][i] * case.M[j][j]).sqrt() * 1e-6),
                );
            }
        }
        let f = model.nonlinear(&s);
        let f_scale = case.f.iter().fold(0.0_f64, |a, &b| a.max(b.abs()));
        for i in 0..3 {
            close(
                &format!("{tag} f[{i}]"),
                f[i],
                case.f[i],
                case.f[i].abs().max(1e-6 * f_scale),
            );
        }
        let out = model.prescribed(&s, case.L1dd);
        let th_scale = case.th1dd.abs().max(case.th2dd.abs());
        close(
            &format!("{tag} th1dd"),
            out.thdd_radps2[0],
            case.th1dd,
            case.th1dd.abs().max(1e-6 * th_scale),
        );
        close(
            &format!("{tag} th2dd"),
            out.thdd_radps2[1],
            case.th2dd,
            case.th2dd.abs().max(1e-6 * th_scale),
        );
        close(&format!("{tag} T"), out.t_n, case.T, case.T);
        close(&format!("{tag} T2"), out.t2_n, case.T2, case.T2);

        let rest = Vector3::new(0.0, 0.0, case.q[2]);
        let h = model.jacobi(&s) - model.potential(&rest);
        let h_scale = if case.h == 0.0 { 1.0 } else { case.h };
        close(&format!("{tag} h"), h, case.h, h_scale);
    }
}
