//! The MAVLink link garbled, cut and restored on UDP, TCP and a serial line; the autopilot
//! rebooting.

use std::sync::atomic::Ordering;

use super::autopilot::{Got, Transport};
use super::{secs, stream_gap_bound, with_daemon, Outcome, Rig};

/// When the link goes down and for how long, seconds.
const CUT_FROM_S: f64 = 2.0;
const CUT_S: f64 = 5.0;

/// The link goes down for 5 s: after it, estimates are fresh within 1.5 s, none over 1 s old
/// arrives, and the frame stream never waits for the link.
fn link_lost(
    rig: &Rig,
    case: &str,
    transport: Transport,
) -> anyhow::Result<Result<String, String>> {
    let (o, _) = with_daemon(rig, case, transport, |d, ap| {
        std::thread::sleep(secs(CUT_FROM_S).saturating_sub(d.t0.elapsed()));
        ap.controls.cut.store(true, Ordering::Relaxed);
        std::thread::sleep(secs(CUT_S));
        ap.controls.cut.store(false, Ordering::Relaxed);
        std::thread::sleep(secs(4.0));
        Ok(String::new())
    })?;
    Ok(judge_link_lost(rig.rate_hz, &o))
}

fn judge_link_lost(rate_hz: f64, o: &Outcome) -> Result<String, String> {
    let base = o.basics()?;
    let ack_gap = o.feed_ok()?;
    let back = secs(CUT_FROM_S + CUT_S);
    let v = &o.received.vision;
    let age_us = |g: &Got| (g.at.as_micros() as u64).saturating_sub(g.usec);
    let fresh = v
        .iter()
        .find(|g| g.at >= back && age_us(g) <= 200_000)
        .ok_or_else(|| "no fresh estimate after the link came back".to_string())?;
    let after = (fresh.at - back).as_secs_f64();
    if after > 1.5 {
        return Err(format!(
            "fresh estimates {after:.2} s after the link came back"
        ));
    }
    let stale = v
        .iter()
        .filter(|g| g.at >= back && age_us(g) > 1_000_000)
        .count();
    if stale > 0 {
        return Err(format!(
            "{stale} estimates more than 1 s old delivered after the link came back"
        ));
    }
    let resets: std::collections::BTreeSet<u8> = v.iter().map(|g| g.reset_counter).collect();
    if resets.len() > 1 {
        return Err(format!(
            "the filter was restarted by a link fault (reset counters {resets:?})"
        ));
    }
    let bound = stream_gap_bound(rate_hz);
    if ack_gap > bound {
        return Err(format!(
            "the frame stream stalled {:.0} ms while the link was down",
            ack_gap.as_secs_f64() * 1e3
        ));
    }
    Ok(format!(
        "link down {CUT_S:.0} s: fresh estimates {after:.2} s after its return, none over 1 s old, no filter restart; frame acks never waited over {:.0} ms; {base}",
        ack_gap.as_secs_f64() * 1e3
    ))
}

pub(super) fn link_lost_udp(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    link_lost(rig, "link-lost-udp", Transport::Udp)
}

pub(super) fn link_lost_tcp(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    link_lost(rig, "link-lost-tcp", Transport::Tcp)
}

pub(super) fn link_lost_serial(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    link_lost(rig, "link-lost-serial", Transport::Serial)
}

pub(super) fn link_garbage(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let (o, _) = with_daemon(rig, "link-garbage", Transport::Udp, |_, ap| {
        ap.controls.garbage.store(true, Ordering::Relaxed);
        std::thread::sleep(secs(9.0));
        Ok(String::new())
    })?;
    Ok(judge_link_garbage(rig.rate_hz, &o))
}

fn judge_link_garbage(rate_hz: f64, o: &Outcome) -> Result<String, String> {
    let base = o.basics()?;
    let end = o.received.vision.last().map_or(secs(1.0), |g| g.at);
    let gap = o.max_gap(secs(1.0), end);
    if gap > stream_gap_bound(rate_hz) {
        return Err(format!(
            "the output stopped for {:.0} ms",
            gap.as_secs_f64() * 1e3
        ));
    }
    // The heartbeats between the garbage were still understood: the origin went out.
    let first = o.received.origins.first().ok_or_else(|| {
        "no SET_GPS_GLOBAL_ORIGIN: the autopilot's heartbeats were lost in the garbage".to_string()
    })?;
    Ok(format!(
        "random bytes and broken frames every 5 ms for 9 s: output gap at most {:.0} ms, origin sent at {:.1} s; {base}",
        gap.as_secs_f64() * 1e3,
        first.as_secs_f64()
    ))
}

/// When the autopilot reboots, seconds (it is back 2 s later).
const REBOOT_AT_S: f64 = 8.0;

pub(super) fn autopilot_reboot(rig: &Rig) -> anyhow::Result<Result<String, String>> {
    let (o, _) = with_daemon(rig, "autopilot-reboot", Transport::Tcp, |_, ap| {
        std::thread::sleep(secs(REBOOT_AT_S));
        ap.controls.reboot.store(true, Ordering::Relaxed);
        std::thread::sleep(secs(11.0));
        Ok(String::new())
    })?;
    Ok(judge_reboot(&o))
}

fn judge_reboot(o: &Outcome) -> Result<String, String> {
    let base = o.basics()?;
    let origins = &o.received.origins;
    if origins.len() != 2 {
        return Err(format!(
            "SET_GPS_GLOBAL_ORIGIN sent {} times, expected once per boot (2)",
            origins.len()
        ));
    }
    if origins[1] < secs(REBOOT_AT_S + 2.0) {
        return Err("the second origin went out before the autopilot came back".into());
    }
    let after = o
        .received
        .vision
        .iter()
        .filter(|g| g.at > secs(REBOOT_AT_S + 3.0))
        .count();
    if after == 0 {
        return Err("no estimate after the reboot".into());
    }
    Ok(format!(
        "TCP link dropped 2 s, autopilot clock restarted: origin at {:.1} s and again at {:.1} s, {after} estimates after; {base}",
        origins[0].as_secs_f64(),
        origins[1].as_secs_f64()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    use super::super::autopilot::Received;
    use super::super::feeder::FeedStats;
    use super::super::judge_stream;

    /// 30 Hz estimates for 11 s, arriving 30 ms after capture, none while the link is down.
    fn cut_outcome() -> Outcome {
        let vision = (0..330u64)
            .map(|k| k * 1_000_000 / 30)
            .filter(|&us| !(2_000_000..7_000_000).contains(&us))
            .map(|us| Got {
                at: Duration::from_micros(us + 30_000),
                usec: us,
                error_m: 0.001,
                reset_counter: 0,
            })
            .collect();
        Outcome {
            feed: FeedStats {
                sets: 330,
                max_ack_gap: Duration::from_millis(35),
                error: None,
            },
            received: Received {
                vision,
                nonfinite: 0,
                origins: vec![secs(7.0)],
            },
            stopped: Ok(()),
            log: String::new(),
        }
    }

    #[test]
    fn the_link_lost_judge_fails_what_it_should() {
        assert!(judge_link_lost(30.0, &cut_outcome()).is_ok());
        // Estimates from before the cut delivered after it.
        let mut stale = cut_outcome();
        stale.received.vision.push(Got {
            at: secs(7.1),
            usec: 1_900_000,
            error_m: 0.001,
            reset_counter: 0,
        });
        assert!(judge_link_lost(30.0, &stale).is_err());
        // Back only 2 s after the link.
        let mut late = cut_outcome();
        late.received
            .vision
            .retain(|g| g.at < secs(2.0) || g.at > secs(9.0));
        assert!(judge_link_lost(30.0, &late).is_err());
        // The frame stream waited for the link.
        let mut stalled = cut_outcome();
        stalled.feed.max_ack_gap = secs(1.0);
        assert!(judge_link_lost(30.0, &stalled).is_err());
        // The filter restarted.
        let mut reset = cut_outcome();
        if let Some(g) = reset.received.vision.last_mut() {
            g.reset_counter = 1;
        }
        assert!(judge_link_lost(30.0, &reset).is_err());
        // Something non-finite, a wrong fix, the daemon gone.
        let mut nan = cut_outcome();
        nan.received.nonfinite = 1;
        assert!(judge_link_lost(30.0, &nan).is_err());
        let mut wrong = cut_outcome();
        wrong.received.vision[10].error_m = 0.02;
        assert!(judge_link_lost(30.0, &wrong).is_err());
        let mut dead = cut_outcome();
        dead.stopped = Err("died".into());
        assert!(judge_link_lost(30.0, &dead).is_err());
    }

    #[test]
    fn the_stream_and_garbage_judges_see_a_gap() {
        let mut o = cut_outcome();
        o.received.vision.retain(|g| g.at < secs(2.0));
        assert!(judge_stream(30.0, &o, String::new()).is_ok());
        o.received
            .vision
            .retain(|g| g.at < secs(1.5) || g.at > secs(1.8));
        assert!(judge_stream(30.0, &o, String::new()).is_err());
        assert!(judge_link_garbage(30.0, &o).is_err());
        let mut none = cut_outcome();
        none.received.vision.retain(|g| g.at < secs(2.0));
        none.received.origins.clear();
        assert!(judge_link_garbage(30.0, &none).is_err());
    }
}
