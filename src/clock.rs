//! The daemon's clock: the system's CLOCK_MONOTONIC, in microseconds and nanoseconds.
//!
//! One clock for everything the daemon stamps: frame capture times (V4L2 buffers carry
//! CLOCK_MONOTONIC stamps, and a frame-stream source on the same host stamps with it too), the
//! `usec` of the vision messages, and our TIMESYNC answers, so that an autopilot mapping our
//! `usec` through those answers lands on the right instant (MAVLink TIMESYNC protocol).

/// CLOCK_MONOTONIC, nanoseconds.
pub fn now_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return fallback_ns();
    }
    // time_t and c_long are 64 bits on the Linux targets this runs on.
    ts.tv_sec
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec)
}

/// CLOCK_MONOTONIC, microseconds.
pub fn now_us() -> u64 {
    (now_ns() / 1000).max(0) as u64
}

/// CLOCK_REALTIME, microseconds since the Unix epoch: the clock that chrony or PTP keeps in
/// step across hosts, in which camera nodes and the fusion node exchange capture times.
pub fn realtime_us() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_REALTIME always exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec
        .saturating_mul(1_000_000)
        .saturating_add(ts.tv_nsec / 1000)
}

/// CLOCK_REALTIME minus this clock, microseconds, read now: a capture time `t` of this clock is
/// `t + realtime_offset_us()` on the shared clock.
pub fn realtime_offset_us() -> i64 {
    let a = now_us() as i64;
    let r = realtime_us();
    let b = now_us() as i64;
    r - (a + b) / 2
}

/// Where clock_gettime fails (it does not on Linux): a process-local monotonic clock.
fn fallback_ns() -> i64 {
    use std::sync::OnceLock;
    use std::time::Instant;
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    EPOCH.get_or_init(Instant::now).elapsed().as_nanos() as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn is_the_system_monotonic_clock_and_never_goes_back() {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        let a = now_us();
        // SAFETY: as above.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
        let sys = ts.tv_sec as u64 * 1_000_000 + ts.tv_nsec as u64 / 1000;
        let b = now_us();
        assert!(a <= sys && sys <= b, "{a} {sys} {b}");
        assert!(now_ns() >= b as i64 * 1000);
    }

    #[test]
    fn the_realtime_offset_maps_now_onto_the_system_realtime_clock() {
        let off = realtime_offset_us();
        let mapped = now_us() as i64 + off;
        let real = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_micros() as i64;
        assert!((mapped - real).abs() < 5_000, "{mapped} {real}");
    }
}
