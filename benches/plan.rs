//! Planner solve time per paper case (paper variant, default weights and
//! grid refinement). Run with `cargo bench --bench plan`; the side-by-side
//! comparison with CasADi + IPOPT is `bench/casadi_compare.py`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::{plan, PlanRequest};
use tetherlab::profile::Direction;
use tetherlab::reproduce::PAPER_TF_ORBITS;

fn solve(c: &mut Criterion) {
    let mut group = c.benchmark_group("plan");
    group.sample_size(10);
    for preset in ["orbit-paper", "rig-paper"] {
        let model = Model::new(&ModelParams::preset(preset).expect("preset"));
        for direction in [Direction::Descent, Direction::Ascent] {
            for tf in PAPER_TF_ORBITS {
                let req = PlanRequest::new(direction, tf * model.orbit_period_s());
                group.bench_function(format!("{preset} {direction:?} tf {tf}"), |b| {
                    b.iter(|| plan(black_box(&model), black_box(&req)).expect("converges"))
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, solve);
criterion_main!(benches);
