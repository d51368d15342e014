//! tetherlab: planning, simulation and (later) operation of a turntable rig
//! that emulates a tethered satellite system with a climber
//! (Kojima, Sugimoto & Furukawa, Acta Astronautica 69 (2011) 96-108).
//!
//! - [`dynamics`]: the orbit and rig models of `shared/docs/physics.md`;
//! - [`profile`]: climber profiles L1(t), constant-speed or sampled from CSV;
//! - [`ode`]: the DOP853 integrator with dense output;
//! - [`simulate`]: adaptive integration of a transit with its velocity steps;
//! - [`plan`]: optimal transits (the paper's TPBVP) by Gauss-Newton SQP;
//! - [`check`]: feasibility of a profile against the reel's limits;
//! - [`plot`]: PNG plots in the paper's layout.

pub mod campaign;
pub mod check;
pub mod clock;
pub mod closed_loop;
pub mod conformance;
pub mod csv_rows;
pub mod daemon;
pub mod dynamics;
pub mod filter;
pub mod identify;
pub mod link;
pub mod lockstep;
pub mod monitor;
pub mod ode;
pub mod plan;
pub mod plot;
pub mod profile;
pub mod qemu;
pub mod quantile;
pub mod realtime;
pub mod reproduce;
pub mod rig_config;
pub mod sim_child;
pub mod sim_options;
pub mod simulate;
pub mod vision;
