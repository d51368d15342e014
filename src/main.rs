//! The `tetherlab` command line.
//!
//! Exit codes: 0 success; 1 bad input or a failure (the message names the
//! file, line or field); 2 a usage error (clap); 3 infeasible or refused (a
//! plan that cannot meet its bounds, a profile outside the limits, a run
//! refused before any motion).

mod cli;

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;
use tetherlab::daemon::Refused;
use tetherlab::plan::PlanError;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::Layer;

fn main() -> ExitCode {
    // Colours only for a person at a terminal, and never with NO_COLOR set (no-color.org).
    let colour = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty());
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(colour)
        .with_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        );
    tracing_subscriber::registry()
        .with(stderr)
        .with(tetherlab::daemon::events::json_layer())
        .init();
    match cli::Cli::parse().run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:?}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 3 for an infeasible or refused request, 1 for anything else.
fn exit_code(e: &anyhow::Error) -> u8 {
    // `downcast_ref` finds a context value too (the daemon adds `Refused` as context).
    let refused = e.downcast_ref::<Refused>().is_some() || e.chain().any(|c| c.is::<Refused>());
    let infeasible = e.chain().any(|c| {
        c.downcast_ref::<PlanError>()
            .is_some_and(|p| !matches!(p, PlanError::Invalid(_)))
    });
    if refused || infeasible {
        3
    } else {
        1
    }
}
