//! The firmware's cost per step on the Cortex-M4, measured in QEMU: the QEMU
//! board (`firmware/boards/qemu`) runs under `-icount shift=0`, where every
//! guest instruction advances the virtual clock by 1 ns, so the 25 MHz timer
//! it reads counts 40 instructions a tick. Both fitted axes step at
//! 20 kHz for two seconds; the board reports, each second, the ticks spent in
//! the core's `advance`, the steps, and the longest single `advance`.
//! Run: `cargo bench -p hil-sim --bench step_budget` (after scripts/build-qemu-firmware).

use std::io::Read;
use std::time::Duration;

use firmware_protocol::message::{Action, Axis, Direction, HostMessage};
use hil_sim::external::{EventStream, PinEvent};
use tetherlab::conformance::pty::SerialTransport;
use tetherlab::conformance::Probe;

const INSTRUCTIONS_PER_TICK: f64 = 40.0;

fn main() {
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let tmp = tempfile::tempdir().expect("tmp");
    let image = repo.join(tetherlab::qemu::DEFAULT_IMAGE);
    assert!(image.is_file(), "build the image first: scripts/build-qemu-firmware");
    let qemu = tetherlab::qemu::QemuMcu::start_with(
        &image,
        &tmp.path().join("qemu.log"),
        &["-icount", "shift=0"],
        tetherlab::daemon::START_TIMEOUT,
    )
    .expect("QEMU boots");
    let mut events = serialport::new(qemu.events.display().to_string(), 1_000_000)
        .timeout(Duration::from_millis(20))
        .open()
        .expect("events pty");
    let reader = std::thread::spawn(move || {
        let (mut buf, mut stream, mut loads) = ([0u8; 4096], EventStream::default(), Vec::new());
        let start = std::time::Instant::now();
        while start.elapsed() < Duration::from_secs(8) {
            let n = events.read(&mut buf).unwrap_or(0);
            for e in stream.push(&buf[..n]) {
                if let PinEvent::Load { what, value } = e {
                    loads.push((what, value));
                }
            }
        }
        loads
    });
    let mut t = SerialTransport::open(&qemu.device, 250_000).expect("open");
    let mut p = Probe::new(&mut t);
    let id = p.connect().expect("connect");
    p.send(HostMessage::ClearShutdown).expect("send");
    p.send(HostMessage::Schedule {
        clock: 0,
        action: Action::EnableDrivers { on: true },
    })
    .expect("send");
    let interval = id.clock_hz / 20_000;
    let start = p.mcu_clock().expect("clock") + u64::from(id.clock_hz) / 10;
    for axis in [Axis::Reel, Axis::MainShaft] {
        p.send(HostMessage::ResetStepClock { axis, clock: start })
            .expect("send");
        for (dir, more) in [(Direction::Forward, true), (Direction::Backward, false)] {
            p.send(HostMessage::QueueStep {
                axis,
                dir,
                interval,
                count: 20_000,
                add: 0,
                more,
            })
            .expect("send");
        }
    }
    p.wait(4.0).expect("run");
    drop(p);
    let loads = reader.join().expect("reader");
    let seconds: Vec<[u64; 3]> = loads
        .chunks(3)
        .filter(|c| c.len() == 3)
        .map(|c| [c[0].1, c[1].1, c[2].1])
        .collect();
    let busiest = seconds.iter().max_by_key(|s| s[1]).expect("load reports");
    let per_step = busiest[0] as f64 * INSTRUCTIONS_PER_TICK / busiest[1] as f64;
    let longest = seconds.iter().map(|s| s[2]).max().unwrap_or(0) as f64 * INSTRUCTIONS_PER_TICK;
    println!(
        "step budget (QEMU -icount): {} steps in the busiest second (2 axes at 20 kHz), {per_step:.0} instructions per step in advance(), longest advance() {longest:.0} instructions",
        busiest[1]
    );
    println!(
        "at 180 MHz and 1.5 cycles per instruction, 3 axes at 20 kHz take {:.0} % of the CPU",
        3.0 * 20_000.0 * per_step * 1.5 / 180e6 * 100.0
    );
}
