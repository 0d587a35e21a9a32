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
//!
//! It also measures how fast the autopilot's clock runs against ours (the least-squares slope
//! of the offset over the last [`DRIFT_WINDOW_NS`]): a flight controller's crystal is within
//! some tens of ppm, a simulator that falls behind real time is not (PX4's SIH on a loaded
//! 2-core machine: -10 000 to -17 000 ppm). The autopilot maps our capture times through its
//! own filter of such offsets, which lags a drift that changes: PX4 then placed our samples up
//! to 50 ms from their capture (the acceptance test's PX4 log). Above [`DRIFT_WARN_PPM`] the
//! link warns once.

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
/// The span of samples the drift is fitted over, nanoseconds.
pub const DRIFT_WINDOW_NS: i64 = 20_000_000_000;
/// The drift is told once the samples span this much, nanoseconds.
const DRIFT_MIN_SPAN_NS: i64 = 5_000_000_000;
/// A drift beyond this (parts per million) is no flight controller's crystal: the link warns.
pub const DRIFT_WARN_PPM: f64 = 2000.0;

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
    /// The samples used in the last [`DRIFT_WINDOW_NS`]: (our time at the answer's midpoint,
    /// the offset it measured), nanoseconds.
    recent: std::collections::VecDeque<(i64, f64)>,
    /// Whether the drift has been warned about since the last restart.
    drift_warned: bool,
    /// Our time the offset estimate holds at (the last used answer's midpoint), nanoseconds.
    offset_mid_ns: i64,
    /// The slope of the recent answers' line (0 with fewer than two), fitted once per answer.
    slope: f64,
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
            self.recent.clear();
            self.slope = 0.0;
            self.drift_warned = false;
        }
        let min_rtt = self.min_rtt_ns.map_or(rtt, |m| m.min(rtt));
        self.min_rtt_ns = Some(min_rtt);
        if rtt > MAX_RTT_NS.max(RTT_FACTOR.saturating_mul(min_rtt)) {
            return restarted;
        }
        self.last_rtt_ns = rtt;
        let sample = tc1 as f64 - (ts1 as f64 + now_ns as f64) / 2.0;
        let mid = ts1.saturating_add(rtt / 2);
        // What the estimate says at this answer: the recent answers' line carried on.
        let predicted = self.offset_ns + self.slope * mid.saturating_sub(self.offset_mid_ns) as f64;
        // A jump beyond the round trip's own doubt (and at least 10 ms) restarts the estimate
        // (jitter while the autopilot starts, a clock step). Against the trend a simulator's
        // slow clock is no jump (a plain smoothing lagged 28 ms behind PX4's SIH at -15 000
        // ppm and restarted every few answers).
        let jump = (rtt as f64).max(1e7);
        if self.samples >= MIN_SAMPLES && (sample - predicted).abs() > jump {
            self.samples = 0;
            self.recent.clear();
        }
        self.samples += 1;
        self.recent.push_back((mid, sample));
        while self
            .recent
            .front()
            .is_some_and(|(t, _)| mid.saturating_sub(*t) > DRIFT_WINDOW_NS)
        {
            self.recent.pop_front();
        }
        // The estimate: the recent answers' least-squares line at this one.
        (self.offset_ns, self.slope) = match self.fit() {
            Some((o, slope, t)) => (o + slope * mid.saturating_sub(t) as f64, slope),
            None => (sample, 0.0),
        };
        self.offset_mid_ns = mid;
        restarted
    }

    /// The least-squares line through the recent answers' offsets: (its value at their mean
    /// time, its slope, that mean time); `None` with fewer than two answers or no time between
    /// them.
    fn fit(&self) -> Option<(f64, f64, i64)> {
        let first = self.recent.front()?.0;
        let n = self.recent.len() as f64;
        if n < 2.0 {
            return None;
        }
        let (mut st, mut so) = (0.0, 0.0);
        for (t, o) in &self.recent {
            st += (t - first) as f64;
            so += o;
        }
        let (mt, mo) = (st / n, so / n);
        let (mut stt, mut sto) = (0.0, 0.0);
        for (t, o) in &self.recent {
            let dt = (t - first) as f64 - mt;
            stt += dt * dt;
            sto += dt * (o - mo);
        }
        let slope = sto / stt;
        (stt > 0.0 && slope.is_finite()).then_some((mo, slope, first + mt as i64))
    }

    /// The offset at our time `t_ns`: the last estimate, carried on by the drift when it is
    /// known.
    fn offset_at(&self, t_ns: i64) -> f64 {
        let drift = self.drift_ppm().unwrap_or(0.0) * 1e-6;
        self.offset_ns + drift * t_ns.saturating_sub(self.offset_mid_ns) as f64
    }

    /// How fast the autopilot's clock runs against ours, parts per million (negative: slower),
    /// once the samples span [`DRIFT_MIN_SPAN_NS`].
    pub fn drift_ppm(&self) -> Option<f64> {
        let (first, last) = (self.recent.front()?, self.recent.back()?);
        (last.0.saturating_sub(first.0) >= DRIFT_MIN_SPAN_NS).then_some(self.slope * 1e6)
    }

    /// The warning to give once, when the drift is beyond [`DRIFT_WARN_PPM`].
    pub fn drift_warning(&mut self) -> Option<f64> {
        let d = self.drift_ppm()?;
        (d.abs() > DRIFT_WARN_PPM && !self.drift_warned).then(|| {
            self.drift_warned = true;
            d
        })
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
        let v = ours_us as f64 + self.offset_at(ours_us.saturating_mul(1000) as i64) / 1e3;
        (v.is_finite() && v >= 0.0).then_some(v as u64)
    }

    /// The autopilot's time (microseconds) on our clock, if synced.
    pub fn from_autopilot_us(&self, autopilot_us: u64) -> Option<u64> {
        if !self.is_synced() {
            return None;
        }
        // Our time first without the drift, then the offset at that time.
        let rough = autopilot_us as f64 * 1e3 - self.offset_ns;
        let v = autopilot_us as f64 - self.offset_at(rough as i64) / 1e3;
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

    /// Answers every 100 ms for `secs`, from `t0_ns`, with the autopilot's clock running
    /// `ppm` against ours and a round trip jittering between 0.2 and 0.5 ms.
    fn drifting(ts: &mut TimeSync, t0_ns: i64, secs: i64, ppm: f64) {
        for k in 0..secs * 10 {
            let sent = t0_ns + 100_000_000 * k;
            let rtt = 200_000 + (k * 7919 % 300_000);
            let mid = sent + rtt / 2;
            let their = 7_000_000_000 + mid + ((mid - t0_ns) as f64 * ppm * 1e-6) as i64;
            ts.on_response(sent + rtt, their, sent);
        }
    }

    #[test]
    fn the_drift_of_the_autopilots_clock_is_measured_and_a_simulators_is_warned_about() {
        // A crystal's 30 ppm: measured, no warning.
        let mut ts = TimeSync::new();
        drifting(&mut ts, 1_000_000_000, 4, 30.0);
        assert_eq!(ts.drift_ppm(), None, "under 5 s of samples");
        drifting(&mut ts, 5_000_000_000, 30, 30.0);
        let d = ts.drift_ppm().unwrap();
        assert!((d - 30.0).abs() < 10.0, "{d}");
        assert_eq!(ts.drift_warning(), None);
        // PX4's SIH behind real time by 1.5 %: warned once.
        let mut ts = TimeSync::new();
        drifting(&mut ts, 1_000_000_000, 30, -15_000.0);
        let d = ts.drift_ppm().unwrap();
        assert!((d + 15_000.0).abs() < 50.0, "{d}");
        assert!(ts
            .drift_warning()
            .is_some_and(|w| (w + 15_000.0).abs() < 50.0));
        assert_eq!(ts.drift_warning(), None, "once");
        // ... and tracked: our time 50 ms after the last answer in the autopilot's clock.
        let ours_ns = 1_000_000_000 + 30_000_000_000 + 50_000_000i64;
        let truth_ns = ours_ns + 7_000_000_000 - ((ours_ns - 1_000_000_000) as f64 * 0.015) as i64;
        let mapped = ts.to_autopilot_us((ours_ns / 1000) as u64).unwrap() as i64;
        assert!(
            (mapped - truth_ns / 1000).abs() < 200,
            "{} us off",
            mapped - truth_ns / 1000
        );
        // The window follows: the clock back at the crystal's rate, the drift follows it.
        drifting(&mut ts, 40_000_000_000, 30, 0.0);
        assert!(ts.drift_ppm().unwrap().abs() < 20.0, "{:?}", ts.drift_ppm());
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
