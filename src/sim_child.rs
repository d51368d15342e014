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
    /// waits up to 10 s for its device path.
    pub fn start(bin: &Path, options: &SimOptions, log: Option<&Path>) -> anyhow::Result<Self> {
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
        let line = rx.recv_timeout(Duration::from_secs(10)).unwrap_or_default();
        let device = PathBuf::from(line.trim());
        if device.as_os_str().is_empty() {
            let _ = child.kill();
            let _ = child.wait();
            let why = log.and_then(|l| std::fs::read_to_string(l).ok()).unwrap_or_default();
            bail!("the simulated rig did not start ({}): {}", bin.display(), why.trim());
        }
        Ok(Self { child, device })
    }

    /// Its process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for SimChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
