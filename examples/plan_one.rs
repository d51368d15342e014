use tetherlab::dynamics::{Model, ModelParams};
use tetherlab::plan::*;
use tetherlab::profile::Direction;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let model = Model::new(&ModelParams::preset(&args[1]).unwrap());
    let dir = if args[2] == "ascent" { Direction::Ascent } else { Direction::Descent };
    let tf: f64 = args[3].parse().unwrap();
    let mut req = PlanRequest::new(dir, tf * model.orbit_period_s());
    req.terminal = match args[4].as_str() { "penalty" => Terminal::Penalty, "all" => Terminal::All, _ => Terminal::Paper };
    if args.len() > 5 { req.min_tension_n = Some(args[5].parse().unwrap()); }
    match plan(&model, &req) {
        Ok(p) => println!("J {:.6} (term {:.6} ctrl {:.6}) it {} kkt {:.1e} feas {:.1e} ref {:?} wall {:.3}s xf {:?}", p.j, p.j_terminal, p.j_control, p.iterations, p.kkt_residual, p.constraint_residual, p.refinements, p.wall_s, p.nodes.last().unwrap().as_slice()),
        Err(e) => println!("error: {e}"),
    }
}
