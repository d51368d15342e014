//! `--monitor [ADDR]` of `run` and `dry-run`: the operator's live page.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;

use tetherlab::monitor::{Hub, Monitor};

/// The address `--monitor` serves on when given none.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8080";

/// How long the page stays up after the run, so that it shows the end.
const LINGER: Duration = Duration::from_secs(1);

#[derive(Debug, Clone, Default, Args)]
pub struct MonitorArgs {
    /// Serve the live monitor page at ADDR (default 127.0.0.1:8080; port 0
    /// picks a free one): the camera with its tracked markers, θ1 and θ2
    /// against the model, the phase, the link's health and a stop button.
    /// The URL printed holds the stop button's token.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_ADDR)]
    pub monitor: Option<SocketAddr>,
    /// Allow --monitor on an address other than localhost: the page (camera,
    /// angles, run state) is then open to the network, and its stop to
    /// anyone who has the printed URL.
    #[arg(long, requires = "monitor")]
    pub monitor_expose: bool,
}

impl MonitorArgs {
    /// Starts the monitor when asked, and prints where it is.
    pub fn start(&self, run: &str) -> anyhow::Result<Option<Arc<Hub>>> {
        let Some(addr) = self.monitor else { return Ok(None) };
        let m = Monitor::start(addr, self.monitor_expose)?;
        m.hub.set_run(run);
        if !m.addr.ip().is_loopback() {
            eprintln!(
                "monitor: serving on {} (not localhost): anyone who can reach it sees the camera, the angles and the run's state",
                m.addr
            );
        }
        eprintln!("monitor: {}", m.url());
        eprintln!("monitor: the token in that URL is the page's stop control; a page without it can only watch");
        Ok(Some(m.hub))
    }

    /// Keeps the page up a moment after the run, so that it shows how it ended.
    pub fn linger(hub: &Option<Arc<Hub>>) {
        if hub.is_some() {
            std::thread::sleep(LINGER);
        }
    }
}
