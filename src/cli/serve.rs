//! `tetherlab serve RUNS_DIR`: a read-only web page of past runs and campaigns.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use tetherlab::monitor::browse::Browser;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// The directory of run directories (`runs/`), or of campaigns and
    /// `reproduce` outputs; looked through three levels deep.
    pub runs_dir: PathBuf,
    /// Where to serve (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8081")]
    pub addr: SocketAddr,
    /// Allow an address other than localhost: every run's records, camera
    /// recordings included, are then open to the network (read-only).
    #[arg(long)]
    pub expose: bool,
}

/// Serves until interrupted.
pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.runs_dir.is_dir(),
        "{}: not a directory (give the directory that holds the run directories, e.g. runs/)",
        a.runs_dir.display()
    );
    let root = a
        .runs_dir
        .canonicalize()
        .with_context(|| format!("{}", a.runs_dir.display()))?;
    let b = Browser::bind(a.addr, a.expose, root.clone())?;
    if !b.addr.ip().is_loopback() {
        eprintln!(
            "serve: on {} (not localhost): anyone who can reach it can read every run under {}",
            b.addr,
            root.display()
        );
    }
    eprintln!(
        "serve: http://{}/  (read-only: {}; Ctrl-C ends it)",
        b.addr,
        root.display()
    );
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async {
        tokio::select! {
            r = b.serve() => r.context("the server stopped"),
            _ = tokio::signal::ctrl_c() => Ok(()),
        }
    })
}
