//! Time to simulate one 1-orbit constant-speed descent at rtol 1e-9 on each
//! model (target: < 5 ms each). Run with `cargo bench --bench simulate`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::profile::{ConstantSpeed, Direction};
use tetherlab::simulate::{simulate, SimOptions, Tolerances};

fn transit(c: &mut Criterion) {
    for preset in ["orbit-paper", "rig-paper"] {
        let model = Model::new(&ModelParams::preset(preset).expect("preset"));
        let (a, b) = Direction::Descent.endpoints_m(model.l_m, model.e_m);
        let profile = ConstantSpeed {
            l1_start_m: a,
            l1_end_m: b,
            duration_s: model.orbit_period_s(),
            ramp_mps2: None,
        };
        let opts = SimOptions {
            tol: Tolerances {
                rtol: 1e-9,
                atol: 1e-12,
            },
            samples: 1001,
            ..SimOptions::default()
        };
        c.bench_function(
            &format!("simulate 1-orbit transit, {preset}, rtol 1e-9, 1001 samples"),
            |bench| {
                bench.iter(|| simulate(black_box(&model), black_box(&profile), black_box(&opts)).expect("integrates"))
            },
        );
    }
}

criterion_group!(benches, transit);
criterion_main!(benches);
