//! The output policy: for the newest estimate, whether a vision message goes out now, with
//! which `usec` and which `reset_counter`. It is pure (the clock is an argument), so the live
//! link ([`super::task`]) and `replay` apply the same rules, and it is tested alone.
//!
//! The rules, in order, each time the link's rate ticks:
//! 1. an estimate made more than `lost_timeout_us` ago is stale: nothing goes out, and the
//!    silence counts as a gap (withheld once per gap);
//! 2. an estimate already judged (same `seq`) is not judged again;
//! 3. an estimate whose largest position sigma exceeds `max_sigma_m` (or is NaN) is withheld:
//!    an estimator fuses whatever it gets;
//! 4. with `timestamps = "timesync"`, a capture time in our future (beyond
//!    [`FUTURE_SLACK_US`]) is withheld: it would map into the autopilot's future;
//! 5. otherwise it goes out stamped with its capture time, and the reset counter is incremented
//!    when a gap or a new filter epoch came since something was last sent (MAVLink's
//!    `reset_counter`: PX4's EKF2 and ArduPilot's EKF3 reset their vision fusion when it
//!    changes, instead of fusing a jump).

use super::settings::TimestampSource;
use crate::fusion::OutgoingEstimate;
use crate::link::messages;

/// A capture time at most this far in our future is taken as now's (clock granularity between
/// threads), microseconds; beyond it the estimate is withheld.
pub const FUTURE_SLACK_US: u64 = 1_000;

/// The settings the policy follows (from `[link]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutputPolicy {
    pub lost_timeout_us: u64,
    pub max_sigma_m: f64,
    pub timestamps: TimestampSource,
}

/// What to do with the newest estimate now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// No estimate yet, or the newest was judged already.
    Nothing,
    /// Older than `lost_timeout_us`; `first` for the first tick of this gap.
    Stale { first: bool },
    /// Its sigma exceeds `max_sigma_m`.
    Uncertain,
    /// Its capture time lies in our future.
    Future,
    /// Send it with this `usec` and reset counter; then call [`Output::sent`] if it went out.
    Send { usec: u64, reset_counter: u8 },
}

/// What the policy remembers between ticks, per connection.
#[derive(Debug, Clone, Default)]
pub struct Output {
    last_seq: Option<u64>,
    /// Something was sent (a reset needs a before).
    sent_any: bool,
    epoch: Option<u32>,
    gap: bool,
    reset_counter: u8,
}

impl Output {
    /// Judges the newest estimate at `now_us` (our clock).
    pub fn decide(
        &mut self,
        p: &OutputPolicy,
        est: Option<&OutgoingEstimate>,
        now_us: u64,
    ) -> Decision {
        let Some(est) = est else {
            return Decision::Nothing;
        };
        // Staleness first: a silence after the last sent estimate is a loss too.
        if now_us.saturating_sub(est.made_us) > p.lost_timeout_us {
            let first = !self.gap;
            self.gap = true;
            return Decision::Stale { first };
        }
        if self.last_seq == Some(est.seq) {
            return Decision::Nothing;
        }
        // Each estimate is judged once, sent or not.
        self.last_seq = Some(est.seq);
        let sigma = messages::largest_sigma(&est.covariance);
        if sigma.is_nan() || sigma > p.max_sigma_m {
            return Decision::Uncertain;
        }
        if p.timestamps == TimestampSource::Timesync
            && est.capture_us > now_us.saturating_add(FUTURE_SLACK_US)
        {
            return Decision::Future;
        }
        if self.gap || self.epoch.is_some_and(|e| e != est.reset_epoch) {
            if self.sent_any {
                self.reset_counter = self.reset_counter.wrapping_add(1);
            }
            self.gap = false;
        }
        self.epoch = Some(est.reset_epoch);
        Decision::Send {
            usec: est.capture_us,
            reset_counter: self.reset_counter,
        }
    }

    /// The message of the last [`Decision::Send`] went out.
    pub fn sent(&mut self) {
        self.sent_any = true;
    }

    /// The reset counter the next message would carry.
    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    const POLICY: OutputPolicy = OutputPolicy {
        lost_timeout_us: 200_000,
        max_sigma_m: 0.01,
        timestamps: TimestampSource::Source,
    };

    fn est(seq: u64, t_us: u64, sigma_m: f64, epoch: u32) -> OutgoingEstimate {
        OutgoingEstimate {
            seq,
            capture_us: t_us,
            made_us: t_us,
            arrival_us: t_us,
            position: crate::geometry::RoomPoint::new(0.1, 0.2, 1.0),
            covariance: Matrix3::identity() * sigma_m * sigma_m,
            velocity: crate::geometry::RoomVelocity::new(0.0, 0.0, 0.0),
            velocity_covariance: Matrix3::identity(),
            reset_epoch: epoch,
            cameras: 2,
            attitude: None,
            kind: crate::fusion::FixKind::Light,
        }
    }

    fn send(o: &mut Output, e: &OutgoingEstimate, now: u64) -> Option<u8> {
        match o.decide(&POLICY, Some(e), now) {
            Decision::Send { reset_counter, .. } => {
                o.sent();
                Some(reset_counter)
            }
            _ => None,
        }
    }

    #[test]
    fn each_estimate_goes_out_once_stamped_with_its_capture_time() {
        let mut o = Output::default();
        let e = est(1, 1_000_000, 0.001, 0);
        assert_eq!(
            o.decide(&POLICY, Some(&e), 1_010_000),
            Decision::Send {
                usec: 1_000_000,
                reset_counter: 0
            }
        );
        o.sent();
        assert_eq!(o.decide(&POLICY, Some(&e), 1_020_000), Decision::Nothing);
        assert_eq!(o.decide(&POLICY, None, 1_020_000), Decision::Nothing);
    }

    #[test]
    fn a_stale_estimate_is_withheld_once_per_gap_and_the_next_one_resets() {
        let mut o = Output::default();
        assert_eq!(send(&mut o, &est(1, 0, 0.001, 0), 0), Some(0));
        let e = est(1, 0, 0.001, 0);
        assert_eq!(
            o.decide(&POLICY, Some(&e), 300_000),
            Decision::Stale { first: true }
        );
        assert_eq!(
            o.decide(&POLICY, Some(&e), 310_000),
            Decision::Stale { first: false }
        );
        assert_eq!(send(&mut o, &est(2, 400_000, 0.001, 0), 400_000), Some(1));
        // No gap, same epoch: the counter stays.
        assert_eq!(send(&mut o, &est(3, 410_000, 0.001, 0), 410_000), Some(1));
        // A new filter epoch resets it.
        assert_eq!(send(&mut o, &est(4, 420_000, 0.001, 1), 420_000), Some(2));
    }

    #[test]
    fn nothing_sent_yet_means_nothing_to_reset() {
        let mut o = Output::default();
        let e = est(1, 0, 0.001, 0);
        assert_eq!(
            o.decide(&POLICY, Some(&e), 300_000),
            Decision::Stale { first: true }
        );
        assert_eq!(send(&mut o, &est(2, 400_000, 0.001, 3), 400_000), Some(0));
    }

    #[test]
    fn uncertain_and_future_estimates_are_withheld() {
        let mut o = Output::default();
        let wide = est(1, 0, 0.02, 0);
        assert_eq!(o.decide(&POLICY, Some(&wide), 0), Decision::Uncertain);
        let mut nan = est(2, 0, 0.001, 0);
        nan.covariance[(0, 0)] = f64::NAN;
        assert_eq!(o.decide(&POLICY, Some(&nan), 0), Decision::Uncertain);
        let ts = OutputPolicy {
            timestamps: TimestampSource::Timesync,
            ..POLICY
        };
        let ahead = est(3, 10_000, 0.001, 0);
        assert_eq!(o.decide(&ts, Some(&ahead), 5_000), Decision::Future);
        // Within the slack it is now's.
        let near = est(4, 5_500, 0.001, 0);
        assert!(matches!(
            o.decide(&ts, Some(&near), 5_000),
            Decision::Send { usec: 5_500, .. }
        ));
        // The source's own clock may be anywhere.
        let own = est(5, 10_000_000, 0.001, 0);
        assert!(matches!(
            o.decide(&POLICY, Some(&own), 9_990_000),
            Decision::Send { .. }
        ));
    }
}
