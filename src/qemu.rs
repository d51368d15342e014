//! The firmware in QEMU as an MCU (`tetherlab dry-run --mcu qemu`, the
//! conformance suite's implementation (c)):
//! `qemu-system-arm -M mps2-an386` with the board image of
//! `firmware/boards/qemu`, its UART0 (the protocol) and UART1 (pin events for
//! the simulated rig's physics) on two ptys.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{bail, Context};

/// Where `scripts/build-qemu-firmware` puts the image (from the repository root).
pub const DEFAULT_IMAGE: &str = "target/qemu/thumbv7em-none-eabihf/release/firmware-qemu";

/// `O_NOCTTY` on Linux: opening a pty must not make it our controlling terminal.
const O_NOCTTY: i32 = 0o400;

/// A running QEMU; killed when dropped.
#[derive(Debug)]
pub struct QemuMcu {
    child: Child,
    /// The protocol's pty (UART0).
    pub device: PathBuf,
    /// The pin events' pty (UART1).
    pub events: PathBuf,
    _held: Vec<std::fs::File>,
}

impl QemuMcu {
    /// Boots `image`, logging QEMU's output to `log`.
    pub fn start(image: &Path, log: &Path) -> anyhow::Result<Self> {
        Self::start_with(image, log, &[], crate::daemon::START_TIMEOUT)
    }

    /// The SCHED_FIFO priority of QEMU: below the serial link's ([`crate::realtime::FIFO_PRIORITY`]).
    pub const FIFO_PRIORITY: u8 = QEMU_FIFO_PRIORITY;

    /// As [`QemuMcu::start`], with more QEMU arguments (`-icount shift=0`
    /// for a measurement), waiting up to `timeout` for its ptys.
    pub fn start_with(image: &Path, log: &Path, extra: &[&str], timeout: Duration) -> anyhow::Result<Self> {
        if !image.is_file() {
            bail!(
                "no QEMU firmware image at {}: build it with scripts/build-qemu-firmware (or give --qemu-firmware)",
                image.display()
            );
        }
        let mut child = qemu_command(extra)
            .arg("-kernel")
            .arg(image)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .context("cannot start qemu-system-arm (install it with scripts/setup)")?;
        let mut log_file = std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
        let lines = tee_output(&mut child, &log_file)?;
        let ptys = match two_ptys(&lines, timeout) {
            Ok(p) => p,
            Err(why) => {
                let _ = child.kill();
                let status = child.wait().map_or("unknown".into(), |s| s.to_string());
                let _ = writeln!(log_file, "tetherlab: QEMU {why} ({status})");
                bail!("QEMU {why} ({status}; see {})", log.display());
            }
        };
        // QEMU notices an opened pty only when it polls (once a second) and
        // drops what the firmware writes until then: open both, then wait.
        let mut held = Vec::new();
        for p in &ptys {
            let f = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .custom_flags(O_NOCTTY)
                .open(p)
                .with_context(|| format!("cannot open {}", p.display()))?;
            held.push(f);
        }
        std::thread::sleep(Duration::from_millis(1_200));
        let [device, events] = ptys;
        Ok(Self {
            child,
            device,
            events,
            _held: held,
        })
    }
}

/// `qemu-system-arm` for the mps2-an386 board with both UARTs on ptys, in a
/// process group of its own. The emulated MCU must not be descheduled by the
/// PC's load more than a real one is: QEMU runs at SCHED_FIFO where allowed,
/// below the host's serial link (which must always preempt it). Not under
/// `-icount` (`extra` given): a measurement runs as it is.
fn qemu_command(extra: &[&str]) -> Command {
    let realtime = extra.is_empty() && realtime_allowed();
    let mut cmd = crate::sim_child::dying_with_us();
    if realtime {
        cmd.args(["chrt", "-f", &QEMU_FIFO_PRIORITY.to_string()]);
    }
    cmd.arg("qemu-system-arm");
    if realtime {
        tracing::info!(priority = QEMU_FIFO_PRIORITY, "QEMU at real-time priority (SCHED_FIFO)");
    } else if extra.is_empty() {
        tracing::warn!("QEMU at normal priority (SCHED_FIFO not allowed): a busy PC delays the emulated MCU");
    }
    cmd.process_group(0)
        .args([
            "-M",
            "mps2-an386",
            "-nographic",
            "-monitor",
            "none",
            "-serial",
            "pty",
            "-serial",
            "pty",
        ])
        .args(extra);
    cmd
}

/// Copies the child's stdout and stderr to `log`, line by line, and hands
/// each line on (the ptys QEMU opened are named there).
fn tee_output(child: &mut Child, log: &std::fs::File) -> anyhow::Result<std::sync::mpsc::Receiver<String>> {
    let (tx, rx) = std::sync::mpsc::channel();
    let pipes = [
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn std::io::Read + Send>),
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn std::io::Read + Send>),
    ];
    for pipe in pipes.into_iter().flatten() {
        let (tx, mut log) = (tx.clone(), log.try_clone()?);
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                let _ = writeln!(log, "{line}");
                let _ = tx.send(line);
            }
        });
    }
    Ok(rx)
}

/// The first two ptys QEMU names in its output within `timeout`, or what went wrong.
fn two_ptys(lines: &std::sync::mpsc::Receiver<String>, timeout: Duration) -> Result<[PathBuf; 2], String> {
    use std::sync::mpsc::RecvTimeoutError;
    let started = crate::clock::Stopwatch::start();
    let mut ptys = Vec::new();
    while ptys.len() < 2 {
        let line = match lines.recv_timeout(started.left(timeout)) {
            Ok(l) => l,
            Err(RecvTimeoutError::Timeout) => {
                return Err(format!(
                    "named {} of its two serial ptys within {:.0} s",
                    ptys.len(),
                    timeout.as_secs_f64()
                ))
            }
            Err(RecvTimeoutError::Disconnected) => {
                return Err(format!("exited after naming {} of its two serial ptys", ptys.len()))
            }
        };
        if let Some(p) = line.split_whitespace().find(|w| w.starts_with("/dev/pts/")) {
            ptys.push(PathBuf::from(p));
        }
    }
    Ok([ptys[0].clone(), ptys[1].clone()])
}

impl Drop for QemuMcu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// QEMU's SCHED_FIFO priority.
const QEMU_FIFO_PRIORITY: u8 = crate::realtime::FIFO_PRIORITY - 10;

/// `chrt -f` works here (root, `CAP_SYS_NICE` or an `rtprio` limit).
fn realtime_allowed() -> bool {
    Command::new("chrt")
        .args(["-f", &QEMU_FIFO_PRIORITY.to_string(), "true"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}
