//! Clock offset to the autopilot from TIMESYNC exchanges (MAVLink's TIMESYNC protocol).
//!
//! We send `tc1 = 0, ts1 = our time (ns)`; the autopilot answers `tc1 = its time (ns)` with our
//! `ts1` echoed. With the answer received at our time `t2`, the round trip is `t2 - ts1` and
//! the offset (autopilot minus ours) is `tc1 - (ts1 + t2) / 2`. Samples whose round trip is
//! long for this link (over 10 ms, or over three times the shortest seen when the link is
//! slower, as a telemetry radio is) are dropped; the rest are smoothed. A reboot (the
//! autopilot's clock going back) is seen in any answer, whatever its round trip. Requests from
//! the autopilot (`tc1 = 0`) are answered at once (PX4 needs hundreds of them to converge).
//!
//! The `usec` we send is our own capture time (the autopilot maps it with our answers), so
//! this estimate serves the reboot detection and the status line, not the messages.

/// Round trips up to this are always used, nanoseconds.
const MAX_RTT_NS: i64 = 10_000_000;
/// On a slower link, round trips up to this many times the shortest seen are used.
const RTT_FACTOR: i64 = 3;
/// Answers with a round trip beyond this are not answers to a recent request, nanoseconds.
const ABSURD_RTT_NS: i64 = 10_000_000_000;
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
    /// The shortest round trip seen since the last restart, nanoseconds.
    min_rtt_ns: Option<i64>,
    /// Answers received, used or not.
    pub answers: u64,
}

impl TimeSync {
    pub fn new() -> Self {
        Self::default()
    }

    /// Handles the autopilot's answer to one of our requests, received at `now_ns`; true when
    /// the autopilot's clock restarted (it rebooted) and the estimate started again.
    pub fn on_response(&mut self, now_ns: i64, tc1: i64, ts1: i64) -> bool {
        let rtt = now_ns.saturating_sub(ts1);
        if !(0..=ABSURD_RTT_NS).contains(&rtt) || tc1 <= 0 {
            return false;
        }
        self.answers += 1;
        // A reboot sets the autopilot's clock back: seen whatever the round trip.
        let restarted = self.last_tc1.is_some_and(|t| tc1 < t - CLOCK_BACK_NS);
        self.last_tc1 = Some(tc1);
        if restarted {
            self.samples = 0;
            self.min_rtt_ns = None;
        }
        let min_rtt = self.min_rtt_ns.map_or(rtt, |m| m.min(rtt));
        self.min_rtt_ns = Some(min_rtt);
        if rtt > MAX_RTT_NS.max(RTT_FACTOR.saturating_mul(min_rtt)) {
            return restarted;
        }
        self.last_rtt_ns = rtt;
        let sample = tc1 as f64 - (ts1 as f64 + now_ns as f64) / 2.0;
        // Fast convergence first, then a slow filter.
        let alpha = if self.samples < 20 {
            1.0 / f64::from(self.samples + 1)
        } else {
            0.05
        };
        // A jump beyond the round trip's own doubt (and at least 10 ms) restarts the estimate
        // (jitter while the autopilot starts, a clock step).
        let jump = (rtt as f64).max(1e7);
        if self.samples == 0
            || (self.samples >= MIN_SAMPLES && (sample - self.offset_ns).abs() > jump)
        {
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

    /// The autopilot's time (microseconds) on our clock, if synced.
    pub fn from_autopilot_us(&self, autopilot_us: u64) -> Option<u64> {
        if !self.is_synced() {
            return None;
        }
        let v = autopilot_us as f64 - self.offset_ns / 1e3;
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

    #[test]
    fn a_telemetry_radio_converges_and_its_reboots_are_seen() {
        // 60 to 90 ms round trips, as over a 57600 baud radio: never under 10 ms.
        let mut ts = TimeSync::new();
        let offset = -3_000_000_000i64;
        for k in 0..40i64 {
            let sent = 10_000_000_000 + 100_000_000 * k;
            let rtt = 60_000_000 + (k % 4) * 10_000_000;
            ts.on_response(sent + rtt, sent + rtt / 2 + offset, sent);
        }
        assert!(ts.is_synced(), "{} answers, none used", ts.answers);
        assert!(
            (ts.offset_ns() - offset as f64).abs() < 1e6,
            "{}",
            ts.offset_ns()
        );
        // One answer delayed by a burst of traffic (400 ms) is not used.
        let before = ts.offset_ns();
        let sent = 20_000_000_000i64;
        ts.on_response(sent + 400_000_000, sent + 300_000_000 + offset, sent);
        assert_eq!(ts.offset_ns(), before);
        // A reboot over the same radio is told.
        let sent = 21_000_000_000i64;
        assert!(ts.on_response(sent + 70_000_000, 2_000_000_000, sent));
    }
}
