//! `tetherlab campaign`: a Monte Carlo over the simulated rig (issue 14,
//! section 3). Each draw is one rig: its friction, inclination, masses and
//! release angles, its camera's noise and latency, its link's losses. Four
//! strategies run the same draw:
//!
//! - **constant speed**, ramped as hard as the reel allows while both
//!   tensions keep the closed loop's margin on the nominal model
//!   ([`reel_constant_speed_with_margin`]);
//! - **open-loop optimal** planned on the nominal model;
//! - **open-loop optimal on the identified model**: planned on the model
//!   `tetherlab identify` would give for this rig: its friction and
//!   inclination to the accuracy the identification test measured (1 % on c,
//!   0.01 deg on phi), its masses nominal (identify does not fit them), and
//!   zero release angles (they differ from run to run, so no earlier run
//!   tells them);
//! - **closed loop** ([`crate::closed_loop`]) planned and re-planned on the
//!   identified model, as a researcher runs it after identifying the rig.
//!
//! Every optimal plan fixes both angles at tf (the closed loop's terminal
//! form). Draws are seeded one by one from the campaign's seed, so a campaign
//! is reproducible whatever the thread count, and they run in parallel on
//! every core (rayon).

pub mod design;
mod report;
pub mod shard;

pub use design::Design;
pub use report::{summarise, write_figure, write_table, Summary};
pub use shard::{Manifest, MergeError, Share};

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::check::{check_profile_from, reel_constant_speed_with_margin, Limits, CHECK_SAMPLES};
use crate::closed_loop::{run_closed_loop, Camera, Controller, Deadline, LinkFaults, LoopConfig, ReplanRecord};
use crate::dynamics::{Model, ModelParams, RigParams};
use crate::plan::{plan, PlanRequest, Terminal};
use crate::profile::{ConstantSpeed, Direction, Profile, SampledProfile};
use crate::reproduce::PAPER_TF_ORBITS;
use crate::simulate::{simulate, Angles, SimOptions};

/// The spread of the draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Mismatch {
    /// Release angles and... each of th1, th2 uniform in +-this [rad].
    pub release_rad: f64,
    /// Friction (damping ratio) times a factor log-uniform in this range.
    pub friction_factor: [f64; 2],
    /// Inclination uniform in +-this around nominal [deg].
    pub inclination_deg: f64,
    /// Each mass times 1 + uniform in +-this.
    pub mass_rel: f64,
    /// Camera noise uniform in this range [rad].
    pub noise_rad: [f64; 2],
    /// Camera latency uniform in this range [s].
    pub latency_s: [f64; 2],
    /// Chance a re-plan's replacement does not take.
    pub loss_probability: f64,
}

impl Default for Mismatch {
    /// The distribution; camera figures around the tracker's measured
    /// accuracy (under 3 mrad RMS) and the live path's latency (2 frames).
    fn default() -> Self {
        Self {
            release_rad: 0.05,
            friction_factor: [0.5, 2.0],
            inclination_deg: 0.5,
            mass_rel: 0.10,
            noise_rad: [0.5e-3, 3e-3],
            latency_s: [0.01, 0.05],
            loss_probability: 0.05,
        }
    }
}

/// The four strategies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    /// Constant speed, ramped within the reel's limit and the tension margin.
    ConstantSpeed,
    /// Optimal, planned on the nominal model.
    OpenLoop,
    /// Optimal, planned on the identified model.
    OpenLoopIdentified,
    /// Planned on the identified model, re-planned on it from the live angles.
    ClosedLoop,
}

impl Strategy {
    /// All four, in table order.
    pub const ALL: [Strategy; 4] = [
        Strategy::ConstantSpeed,
        Strategy::OpenLoop,
        Strategy::OpenLoopIdentified,
        Strategy::ClosedLoop,
    ];

    /// Its name in tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::ConstantSpeed => "constant-speed",
            Strategy::OpenLoop => "open-loop",
            Strategy::OpenLoopIdentified => "open-loop-identified",
            Strategy::ClosedLoop => "closed-loop",
        }
    }
}

/// One of the paper's six transits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Case {
    /// Direction.
    pub direction: Direction,
    /// Transit time [orbits].
    pub tf_orbits: f64,
}

impl Case {
    /// The paper's six: descent and ascent at 0.6, 0.8 and 1.0 orbits.
    pub fn paper() -> Vec<Case> {
        [Direction::Descent, Direction::Ascent]
            .into_iter()
            .flat_map(|direction| PAPER_TF_ORBITS.map(|tf_orbits| Case { direction, tf_orbits }))
            .collect()
    }

    /// `descent-0.6` and so on.
    pub fn label(&self) -> String {
        let d = match self.direction {
            Direction::Descent => "descent",
            Direction::Ascent => "ascent",
        };
        format!("{d}-{}", self.tf_orbits)
    }
}

/// One strategy on one draw: a row of `campaign.csv`, the same whichever
/// process (or shard) ran it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Case label.
    pub case: String,
    /// Draw index within the case.
    pub draw: usize,
    /// Strategy.
    pub strategy: Strategy,
    /// |th1(tf)| [rad].
    pub th1_tf_rad: f64,
    /// |th2(tf)| [rad].
    pub th2_tf_rad: f64,
    /// Largest |th1| over 2 orbits after arrival [rad].
    pub residual1_rad: f64,
    /// Largest |th2| over 2 orbits after arrival [rad].
    pub residual2_rad: f64,
    /// Limit or tension violations of the executed profile on the true rig.
    pub violations: usize,
    /// The quantities violated, `+`-separated (`T_N`, `L1ddot_mps2`, ...).
    pub violated: String,
    /// Why it could not run, if it could not (a plan or a simulation failed).
    pub aborted: Option<String>,
    /// Re-plans in force (closed loop).
    pub replans_accepted: usize,
    /// Re-plans that did not take: failed, rejected, late or not delivered.
    pub replans_dropped: usize,
    /// Slowest re-solve [ms] (closed loop; wall clock, so not reproducible:
    /// not a column of `campaign.csv`, but of `campaign.timing.csv`).
    #[serde(skip)]
    pub solve_max_ms: f64,
}

/// A campaign to run.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// The nominal rig.
    pub nominal: RigParams,
    /// The cases.
    pub cases: Vec<Case>,
    /// Draws per case.
    pub draws: usize,
    /// The seed.
    pub seed: u64,
    /// The spread.
    pub mismatch: Mismatch,
    /// The closed loop's settings.
    pub loop_cfg: LoopConfig,
}

/// Runs every draw of every case under all four strategies, in parallel;
/// `on_done` sees each draw's four outcomes as it finishes (from any thread).
/// Fails only if a nominal plan cannot be made.
pub fn run(c: &Campaign, on_done: &(dyn Fn(&[Outcome]) + Sync)) -> anyhow::Result<Vec<Outcome>> {
    run_share(c, &[], Share::WHOLE, on_done)
}

/// [`run`] over `designs` (each case on each design, rows labelled
/// `design/case`; none: `c`'s nominal rig alone), and on `share` of the
/// (design × case, draw) pairs only ([`Share::pairs`], design-major).
pub fn run_share(
    c: &Campaign,
    designs: &[Design],
    share: Share,
    on_done: &(dyn Fn(&[Outcome]) + Sync),
) -> anyhow::Result<Vec<Outcome>> {
    let variants: Vec<(Option<&str>, Campaign)> = if designs.is_empty() {
        vec![(None, c.clone())]
    } else {
        designs
            .iter()
            .map(|d| {
                (
                    Some(d.label.as_str()),
                    Campaign {
                        nominal: d.nominal.clone(),
                        ..c.clone()
                    },
                )
            })
            .collect()
    };
    let prepared = variants
        .iter()
        .map(|(label, v)| prepare(v).map_err(|e| e.context(format!("design {}", label.unwrap_or("nominal")))))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let n = c.cases.len();
    let jobs = share.pairs(variants.len() * n, c.draws);
    let mut out: Vec<Outcome> = jobs
        .par_iter()
        .flat_map_iter(|&(i, d)| {
            let ((label, v), (limits, plans)) = (&variants[i / n], &prepared[i / n]);
            let (mut o, _) = run_draw(v, &c.cases[i % n], d, &plans[i % n], limits);
            if let Some(label) = label {
                o.iter_mut().for_each(|r| r.case = format!("{label}/{}", r.case));
            }
            on_done(&o);
            o
        })
        .collect();
    out.sort_by(|a, b| (&a.case, a.draw, a.strategy).cmp(&(&b.case, b.draw, b.strategy)));
    Ok(out)
}

/// The case labels of a campaign over `designs`, in the order of
/// [`run_share`]'s pairs (design-major).
pub fn case_labels(c: &Campaign, designs: &[Design]) -> Vec<String> {
    if designs.is_empty() {
        return c.cases.iter().map(Case::label).collect();
    }
    designs
        .iter()
        .flat_map(|d| c.cases.iter().map(move |k| format!("{}/{}", d.label, k.label())))
        .collect()
}

/// One draw of each of `c`'s cases, for a study of it: its four outcomes
/// and the closed loop's re-plan records (the same draw as in [`run`]).
pub fn study_draw(c: &Campaign, d: usize) -> anyhow::Result<Vec<(Vec<Outcome>, Vec<ReplanRecord>)>> {
    let (limits, plans) = prepare(c)?;
    Ok(c.cases
        .iter()
        .zip(&plans)
        .map(|(case, plans)| run_draw(c, case, d, plans, &limits))
        .collect())
}

/// Each case's request, optimal plan and constant-speed transit on the nominal rig.
type Plans = Vec<(PlanRequest, SampledProfile, ConstantSpeed)>;

fn prepare(c: &Campaign) -> anyhow::Result<(Limits, Plans)> {
    let nominal_model = Model::new(&ModelParams::Rig(c.nominal.clone()));
    let limits = Limits::from_params(&ModelParams::Rig(c.nominal.clone()), None);
    let mut plans = Vec::new();
    for case in &c.cases {
        let req = request(&nominal_model, case);
        let optimal = plan(&nominal_model, &req)
            .map_err(|e| anyhow::anyhow!("the nominal plan of {} failed: {e}", case.label()))?
            .profile();
        // Ramped as gently as the closed loop's tension margin asks, on the nominal model.
        let constant =
            reel_constant_speed_with_margin(&nominal_model, case.direction, req.tf_s, c.loop_cfg.tension_margin_n)
                .map_err(|e| anyhow::anyhow!("the constant-speed transit of {} failed: {e}", case.label()))?;
        plans.push((req, optimal, constant));
    }
    Ok((limits, plans))
}

/// The request every optimal plan of `case` uses: both angles hard.
pub fn request(model: &Model, case: &Case) -> PlanRequest {
    PlanRequest {
        terminal: Terminal::All,
        ..PlanRequest::new(case.direction, case.tf_orbits * model.orbit_period_s())
    }
}

/// One draw: the true rig and what the loop meets.
#[derive(Debug, Clone)]
struct Draw {
    truth: RigParams,
    identified: RigParams,
    release: Angles,
    camera: Camera,
    rng: Xoshiro256PlusPlus,
}

fn draw(c: &Campaign, case_index: usize, d: usize) -> Draw {
    let seed = c
        .seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((case_index as u64) << 32 | d as u64);
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let m = &c.mismatch;
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.random::<f64>();
    let mut truth = c.nominal.clone();
    truth.damping_ratio *= (u(m.friction_factor[0].ln(), m.friction_factor[1].ln())).exp();
    truth.phi_deg += u(-m.inclination_deg, m.inclination_deg);
    truth.m1_kg *= 1.0 + u(-m.mass_rel, m.mass_rel);
    truth.m2_kg *= 1.0 + u(-m.mass_rel, m.mass_rel);
    let release = [
        u(-m.release_rad, m.release_rad),
        u(-m.release_rad, m.release_rad),
        0.0,
        0.0,
    ];
    let camera = Camera {
        fps: 60.0,
        noise_rad: u(m.noise_rad[0], m.noise_rad[1]),
        latency_s: u(m.latency_s[0], m.latency_s[1]),
    };
    let mut identified = c.nominal.clone();
    // identify's accuracy on its test (about 1 % on c, 0.01 deg on phi), as a uniform error.
    identified.damping_ratio = truth.damping_ratio * (1.0 + u(-0.01, 0.01));
    identified.phi_deg = truth.phi_deg + u(-0.01, 0.01);
    Draw {
        truth,
        identified,
        release,
        camera,
        rng,
    }
}

#[allow(clippy::too_many_arguments)]
fn run_draw(
    c: &Campaign,
    case: &Case,
    d: usize,
    (req, optimal, constant): &(PlanRequest, SampledProfile, ConstantSpeed),
    limits: &Limits,
) -> (Vec<Outcome>, Vec<ReplanRecord>) {
    // Seeded by the case's place among the paper's six, so that a campaign
    // of one case draws the same rigs as the full one.
    let k = Case::paper().iter().position(|x| x == case).unwrap_or(usize::MAX);
    let mut dr = draw(c, k, d);
    let truth = Model::new(&ModelParams::Rig(dr.truth.clone()));
    let blank = |strategy| Outcome {
        case: case.label(),
        draw: d,
        strategy,
        th1_tf_rad: f64::NAN,
        th2_tf_rad: f64::NAN,
        residual1_rad: f64::NAN,
        residual2_rad: f64::NAN,
        violations: 0,
        violated: String::new(),
        aborted: None,
        replans_accepted: 0,
        replans_dropped: 0,
        solve_max_ms: 0.0,
    };
    let mut out = Vec::new();
    let release = dr.release;
    let assess = |strategy, profile: Result<&dyn Profile, String>| {
        let mut o = blank(strategy);
        match profile.and_then(|p| evaluate(&truth, p, release, limits, &mut o)) {
            Ok(()) => {}
            Err(e) => o.aborted = Some(e),
        }
        o
    };
    out.push(assess(Strategy::ConstantSpeed, Ok(constant as &dyn Profile)));
    out.push(assess(Strategy::OpenLoop, Ok(optimal)));
    let ident_model = Model::new(&ModelParams::Rig(dr.identified.clone()));
    let ident = plan(&ident_model, req).map(|p| p.profile());
    out.push(assess(
        Strategy::OpenLoopIdentified,
        ident.as_ref().map(|p| p as &dyn Profile).map_err(|e| e.to_string()),
    ));
    let (o, records) = match &ident {
        Ok(plan) => closed_loop(c, &truth, &mut dr, (&ident_model, req, plan), limits, &assess),
        Err(e) => {
            let mut o = blank(Strategy::ClosedLoop);
            o.aborted = Some(format!("no plan on the identified model: {e}"));
            (o, Vec::new())
        }
    };
    out.push(o);
    (out, records)
}

/// Runs a strategy's profile on the draw's true rig (or records why there is none).
type Assess<'a> = dyn Fn(Strategy, Result<&dyn Profile, String>) -> Outcome + 'a;

/// The closed loop of one draw: planned and re-planned on the identified
/// model, run on the true rig. On the nominal model (whose friction and
/// inclination are off by the whole mismatch) its medians on three ascents and
/// descent-0.6 were 0.26-0.36 of open loop's, against 0.16-0.23 here
/// (issue 22; seed 1, 200 draws; 0.18-0.24 on th1 since issue 25's exact
/// planner Jacobians). A researcher identifies the rig before
/// running the loop on it; its masses stay nominal (identify does not fit them).
fn closed_loop(
    c: &Campaign,
    truth: &Model,
    dr: &mut Draw,
    (model, req, plan): (&Model, &PlanRequest, &SampledProfile),
    limits: &Limits,
    assess: &Assess<'_>,
) -> (Outcome, Vec<ReplanRecord>) {
    let cfg = LoopConfig {
        deadline: Deadline::Record,
        ..c.loop_cfg
    };
    let mut ctl = Controller::new(model, req, *limits, cfg, plan.clone());
    let faults = LinkFaults {
        loss_probability: c.mismatch.loss_probability,
    };
    let ran = run_closed_loop(truth, dr.release, &mut ctl, &dr.camera, &faults, &mut dr.rng);
    let (executed, records) = ctl.into_parts();
    let mut o = assess(
        Strategy::ClosedLoop,
        ran.map(|()| &executed as &dyn Profile).map_err(|e| e.to_string()),
    );
    o.replans_accepted = executed.replans().len();
    o.replans_dropped = records.len() - o.replans_accepted;
    o.solve_max_ms = records.iter().map(|r| r.solve_ms).fold(0.0, f64::max);
    (o, records)
}

/// Runs `profile` on the true rig from `release`, then 2 orbits at rest.
fn evaluate(
    truth: &Model,
    profile: &dyn Profile,
    release: Angles,
    limits: &Limits,
    o: &mut Outcome,
) -> Result<(), String> {
    let tf = profile.duration_s();
    let traj = simulate(
        truth,
        profile,
        &SimOptions {
            samples: (tf * 100.0) as usize + 1,
            observe_s: 2.0 * truth.orbit_period_s(),
            initial: release,
            ..SimOptions::default()
        },
    )
    .map_err(|e| e.to_string())?;
    let at_tf = traj.samples[traj.tf_index].angles;
    o.th1_tf_rad = at_tf[0].abs();
    o.th2_tf_rad = at_tf[1].abs();
    let after = &traj.samples[traj.tf_index..];
    o.residual1_rad = after.iter().map(|s| s.angles[0].abs()).fold(0.0, f64::max);
    o.residual2_rad = after.iter().map(|s| s.angles[1].abs()).fold(0.0, f64::max);
    let (v, _) = check_profile_from(truth, profile, limits, CHECK_SAMPLES, Some(release)).map_err(|e| e.to_string())?;
    o.violations = v.len();
    let mut names: Vec<&str> = v.iter().map(|x| x.quantity).collect();
    names.dedup();
    o.violated = names.join("+");
    Ok(())
}
