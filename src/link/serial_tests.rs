//! The serial link against a real pty: a device that is not one, and the link reset.

use super::*;

#[test]
fn a_path_that_is_not_a_serial_device_is_named_as_such() {
    for (path, what) in [("/dev/null", "not a terminal"), ("/tmp", "a directory")] {
        let Err(e) = SerialLink::open_at(Path::new(path), 115_200) else {
            panic!("{path} opened as a serial port")
        };
        let msg = e.to_string();
        assert!(
            matches!(e, LinkError::NotSerial { .. }) && msg.contains("is not a serial device") && msg.contains(what),
            "{path}: {msg}"
        );
    }
}

/// Spec section 3.1: an MCU may send its first frame of the new session right
/// behind the echo (a telemetry sample due then); the host reads both at once.
#[test]
fn the_sessions_first_frame_behind_the_echo_reaches_the_session() {
    use std::io::{Read, Write};

    use firmware_protocol::frame::encode;
    use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};

    let pty = nix::pty::openpty(None, None).expect("a pty");
    let mut t = tcgetattr(&pty.slave).expect("termios");
    cfmakeraw(&mut t);
    tcsetattr(&pty.slave, SetArg::TCSANOW, &t).expect("raw mode");
    let device = nix::unistd::ttyname(&pty.slave).expect("the slave's path");
    let mut master = std::fs::File::from(pty.master);
    // The MCU: answers the first reset frame, echo and a Clock frame in one write.
    let mcu = std::thread::spawn(move || {
        let (mut decoder, mut byte) = (Decoder::new(), [0u8; 1]);
        loop {
            master.read_exact(&mut byte).expect("the host writes");
            if let Some(Ok(f)) = decoder.push(byte[0]) {
                if f.reset {
                    let mut buf = [0u8; MAX_FRAME];
                    let n = encode_reset(0, f.seq, &mut buf);
                    let mut burst = buf[..n].to_vec();
                    let payload = message::encode(&McuMessage::Clock { clock: 7 }).expect("encodes");
                    let n = encode(0, 0, &payload, &mut buf);
                    burst.extend_from_slice(&buf[..n]);
                    master.write_all(&burst).expect("the host reads");
                    return master;
                }
            }
        }
    });
    let mut link = SerialLink::open_at(&device, 115_200).expect("the pty opens");
    let _master = mcu.join().expect("the MCU thread");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
        .expect("a runtime");
    let got = rt.block_on(async { tokio::time::timeout(Duration::from_secs(1), link.recv()).await });
    let Ok(Ok((msg, _))) = got else {
        panic!("the frame behind the echo was lost: {got:?}")
    };
    assert_eq!(msg, McuMessage::Clock { clock: 7 });
}
