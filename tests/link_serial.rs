//! The MAVLink link over a serial line: a pseudo-terminal pair stands in for the flight
//! controller's USB or UART port.

mod common;

use std::ffi::CStr;
use std::io::Read;
use std::os::fd::FromRawFd;
use std::time::{Duration, Instant};

use fisheye_mocap::daemon::{Daemon, DaemonOptions};
use mavlink::dialects::common::MavMessage;
use mavlink::MavlinkVersion;

/// Opens a pseudo-terminal pair in raw mode: the master as a file, the slave's path.
fn pty() -> (std::fs::File, String, libc::c_int) {
    let (mut master, mut slave) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty writes two descriptors and a NUL-terminated name into the buffers given.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty failed");
    // SAFETY: `slave` is a valid descriptor; termios is plain data.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        libc::tcgetattr(slave, &mut t);
        libc::cfmakeraw(&mut t);
        libc::tcsetattr(slave, libc::TCSANOW, &t);
    }
    // SAFETY: the name buffer was NUL-terminated by openpty.
    let path = unsafe { CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: `master` is a valid, owned descriptor.
    (unsafe { std::fs::File::from_raw_fd(master) }, path, slave)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_and_vision_over_a_serial_line() {
    let (mut master, path, slave) = pty();
    let cfg = common::daemon::config("127.0.0.1:0", &format!("serial:{path}:115200"), "");
    let cams = cfg.cameras().unwrap();
    let d = Daemon::start(&cfg, &DaemonOptions::default())
        .await
        .unwrap();
    let sent = common::daemon::feed(d.listening.tcp().unwrap(), &cams, 0, 20, 3).await;

    let reader = std::thread::spawn(move || {
        let mut bytes = Vec::new();
        let mut buf = [0u8; 4096];
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(3) {
            match master.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => bytes.extend_from_slice(&buf[..n]),
                Err(_) => std::thread::sleep(Duration::from_millis(10)),
            }
            if bytes.len() > 2000 {
                break;
            }
        }
        bytes
    });
    let bytes = tokio::task::spawn_blocking(move || reader.join().unwrap())
        .await
        .unwrap();
    d.stop().await;
    // SAFETY: the slave descriptor is ours and still open.
    unsafe { libc::close(slave) };
    let mut r = mavlink::MavlinkReader::new(bytes.as_slice());
    let (mut hb, mut vpe) = (0, 0);
    while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
        match m {
            MavMessage::HEARTBEAT(_) => hb += 1,
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                assert!(sent.iter().any(|(t, _)| *t == v.usec));
                vpe += 1;
            }
            _ => {}
        }
    }
    assert!(
        hb >= 1,
        "no HEARTBEAT on the serial line ({} bytes)",
        bytes.len()
    );
    assert!(vpe >= 1, "no VISION_POSITION_ESTIMATE on the serial line");
}
