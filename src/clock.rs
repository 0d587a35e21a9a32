//! The daemon's monotonic clock: microseconds and nanoseconds since the process started.

use std::sync::OnceLock;
use std::time::Instant;

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// Microseconds since the first call in this process.
pub fn now_us() -> u64 {
    epoch().elapsed().as_micros() as u64
}

/// Nanoseconds since the first call in this process.
pub fn now_ns() -> i64 {
    epoch().elapsed().as_nanos() as i64
}
