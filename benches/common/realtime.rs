//! The benches' real-time runs: a child under SCHED_FIFO, as the shipped systemd units run the
//! daemon (`CPUSchedulingPolicy=fifo`, `CPUSchedulingPriority=10`).

use std::ffi::OsStr;
use std::process::Command;

/// The SCHED_FIFO priority of the real-time runs, as in config/fisheye-mocap.service.
pub const PRIORITY: &str = "10";

/// Whether this process may start a child at that priority (`chrt -f`: root or CAP_SYS_NICE,
/// as systemd's CPUSchedulingPolicy gives a service).
pub fn permitted() -> bool {
    Command::new("chrt")
        .args(["-f", PRIORITY, "true"])
        .status()
        .is_ok_and(|s| s.success())
}

/// `program` as a command, under `chrt -f PRIORITY` with `realtime` (chrt execs it: the child's
/// pid is the program's).
pub fn command(program: impl AsRef<OsStr>, realtime: bool) -> Command {
    if realtime {
        let mut c = Command::new("chrt");
        c.args(["-f", PRIORITY]).arg(program);
        c
    } else {
        Command::new(program)
    }
}

/// The calling thread to SCHED_FIFO at [`PRIORITY`] (`true`; reset to normal in children it
/// starts), or back to normal scheduling (`false`). Whether it took.
#[allow(dead_code)] // latency.rs only
pub fn this_thread(realtime: bool) -> bool {
    let (policy, priority) = if realtime {
        (
            libc::SCHED_FIFO | libc::SCHED_RESET_ON_FORK,
            PRIORITY.parse().unwrap_or(10),
        )
    } else {
        (libc::SCHED_OTHER, 0)
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: a plain system call on the calling thread (pid 0).
    unsafe { libc::sched_setscheduler(0, policy, &param) == 0 }
}
