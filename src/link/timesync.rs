//! Clock offset to the autopilot from TIMESYNC exchanges (MAVLink's TIMESYNC protocol).
//!
//! We send `tc1 = 0, ts1 = our time (ns)`; the autopilot answers `tc1 = its time (ns)` with our
//! `ts1` echoed. With the answer received at our time `t2`, the round trip is `t2 - ts1` and
//! the offset (autopilot minus ours) is `tc1 - (ts1 + t2) / 2`. Samples with a long round trip
//! are dropped; the rest are smoothed. Requests from the autopilot (`tc1 = 0`) are answered at
//! once (PX4 needs hundreds of them to converge).

/// Round trips longer than this are not used, nanoseconds.
const MAX_RTT_NS: i64 = 10_000_000;
/// The autopilot's clock going back by more than this means it rebooted, nanoseconds.
const CLOCK_BACK_NS: i64 = 500_000_000;
/// Samples before the offset is trusted.
const MIN_SAMPLES: u32 = 5;

/// The offset estimate.
#[derive(Debug, Clone, Default)]
pub struct TimeSync {
    offset_ns: f64,
    samples: u32,
    last_rtt_ns: i64,
    /// The autopilot's time in its last answer, nanoseconds.
    last_tc1: Option<i64>,
}

impl TimeSync {
    pub fn new() -> Self {
        Self::default()
    }

    /// Handles the autopilot's answer to one of our requests, received at `now_ns`; true when
    /// the autopilot's clock restarted (it rebooted) and the estimate started again.
    pub fn on_response(&mut self, now_ns: i64, tc1: i64, ts1: i64) -> bool {
        let rtt = now_ns - ts1;
        if !(0..=MAX_RTT_NS).contains(&rtt) || tc1 <= 0 {
            return false;
        }
        self.last_rtt_ns = rtt;
        let sample = tc1 as f64 - (ts1 as f64 + now_ns as f64) / 2.0;
        // Fast convergence first, then a slow filter.
        let alpha = if self.samples < 20 {
            1.0 / f64::from(self.samples + 1)
        } else {
            0.05
        };
        // A jump of more than 10 ms means the autopilot rebooted or its clock jumped: restart.
        // A reboot sets the autopilot's clock back; a jump alone (jitter while it starts, a
        // clock step) only restarts the estimate.
        let restarted = self.last_tc1.is_some_and(|t| tc1 < t - CLOCK_BACK_NS);
        self.last_tc1 = Some(tc1);
        if restarted || (self.samples >= MIN_SAMPLES && (sample - self.offset_ns).abs() > 1e7) {
            self.samples = 0;
            self.offset_ns = sample;
        } else {
            self.offset_ns += alpha * (sample - self.offset_ns);
        }
        self.samples += 1;
        restarted
    }

    /// Whether the offset has converged enough to use.
    pub fn is_synced(&self) -> bool {
        self.samples >= MIN_SAMPLES
    }

    /// Our time (microseconds) in the autopilot's clock, if synced.
    pub fn to_autopilot_us(&self, ours_us: u64) -> Option<u64> {
        if !self.is_synced() {
            return None;
        }
        let v = ours_us as f64 + self.offset_ns / 1e3;
        (v.is_finite() && v >= 0.0).then_some(v as u64)
    }

    pub fn offset_ns(&self) -> f64 {
        self.offset_ns
    }

    pub fn last_rtt_ns(&self) -> i64 {
        self.last_rtt_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_to_the_offset_and_ignores_slow_answers() {
        let mut ts = TimeSync::new();
        let offset = 5_000_000_000i64; // the autopilot's clock is 5 s ahead
        for k in 0..30 {
            let sent = 1_000_000 * k;
            let rtt = 200_000 + (k % 3) * 10_000;
            let their = sent + rtt / 2 + offset;
            ts.on_response(sent + rtt, their, sent);
        }
        assert!(ts.is_synced());
        assert!(
            (ts.offset_ns() - offset as f64).abs() < 20_000.0,
            "{}",
            ts.offset_ns()
        );
        let before = ts.offset_ns();
        ts.on_response(100_000_000_000, 1, 1); // absurd round trip
        assert_eq!(ts.offset_ns(), before);
        assert_eq!(ts.to_autopilot_us(1_000_000), Some(1_000_000 + 5_000_000));
        assert_eq!(TimeSync::new().to_autopilot_us(5), None);
        // Its clock back to zero: a reboot, told once; a 50 ms step forward is not one.
        let t = 40_000_000_000i64;
        assert!(!ts.on_response(t + 200_000, t + 100_000 + offset + 50_000_000, t));
        assert!(ts.on_response(t + 1_200_000, 1_000_000, t + 1_000_000));
        assert!(!ts.on_response(t + 2_200_000, 2_000_000, t + 2_000_000));
    }
}
