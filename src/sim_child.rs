//! Starting the simulated rig, `tetherlab-sim`, as a child process: the one
//! place that does it (the dry-run, `doctor`'s and the conformance suite's
//! tests). It prints its pty's path as its first line; the child is killed
//! when this is dropped, so a failed start or a finished run leaves no
//! simulator behind.

use std::io::BufRead;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};

pub use crate::daemon::START_TIMEOUT;
use crate::sim_options::SimOptions;

/// A running `tetherlab-sim`; killed on drop.
#[derive(Debug)]
pub struct SimChild {
    child: Child,
    /// Its pty (the device a dry-run's link opens).
    pub device: PathBuf,
}

impl SimChild {
    /// Starts `bin` with `options`, its stderr into `log` (or nowhere), in a
    /// process group of its own (a Ctrl-C at the terminal reaches only the
    /// daemon, which then stops the simulated rig in a controlled way), and
    /// waits up to [`START_TIMEOUT`] for its device path.
    pub fn start(bin: &Path, options: &SimOptions, log: Option<&Path>) -> anyhow::Result<Self> {
        Self::start_within(bin, options, log, START_TIMEOUT)
    }

    /// As [`SimChild::start`], waiting up to `timeout` for the device path.
    pub fn start_within(
        bin: &Path,
        options: &SimOptions,
        log: Option<&Path>,
        timeout: Duration,
    ) -> anyhow::Result<Self> {
        let stderr = match log {
            Some(l) => Stdio::from(std::fs::File::create(l).with_context(|| format!("cannot create {}", l.display()))?),
            None => Stdio::null(),
        };
        let mut child = Command::new(bin)
            .process_group(0)
            .args(options.args().iter().flatten())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .with_context(|| format!("cannot start the simulated rig {}", bin.display()))?;
        let stdout = child.stdout.take().context("no stdout")?;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = std::io::BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let line = rx.recv_timeout(timeout);
        let device = PathBuf::from(line.as_deref().unwrap_or_default().trim());
        if device.as_os_str().is_empty() {
            let _ = child.kill();
            let status = child.wait().map_or("unknown".into(), |s| s.to_string());
            let what = match line {
                Err(_) => format!("printed no pty within {:.0} s", timeout.as_secs_f64()),
                Ok(_) => format!("exited before printing its pty ({status})"),
            };
            let why = log.and_then(|l| std::fs::read_to_string(l).ok()).unwrap_or_default();
            let why = match (why.trim(), log) {
                ("", Some(l)) => format!("{} is empty", l.display()),
                ("", None) => "no log".into(),
                (w, _) => w.to_string(),
            };
            bail!("the simulated rig {} {what}: {why}", bin.display());
        }
        Ok(Self { child, device })
    }

    /// Its process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

/// A command that runs the program given as its next arguments and dies with
/// this process, even by `kill -9`, for a child we cannot change (QEMU):
/// `setpriv --pdeathsig KILL` (util-linux) sets the parent-death signal, then
/// a shell checks that its parent is still this process (it could have died
/// before the signal was set) and execs the program. The death signal follows
/// the thread that spawns: spawn from a thread that lives as long as the run
/// (the main thread). `tetherlab-sim` watches its parent itself.
pub fn dying_with_us() -> Command {
    let mut cmd = Command::new("setpriv");
    cmd.args([
        "--pdeathsig",
        "KILL",
        "--",
        "sh",
        "-c",
        r#"[ "$PPID" = "$1" ] || exit 70; shift; exec "$@""#,
        "tetherlab-child",
    ])
    .arg(std::process::id().to_string());
    cmd
}

impl Drop for SimChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
