//! The fault suite's flight cases: lockstep closed-loop flights with faults injected into what
//! the cameras see (and into the link), each judged against what the daemon must then do.
//!
//! Cases:
//! * `one-camera-dark`: one camera of four sees nothing for 5 s; the output has no gap and no
//!   estimate is off by more than the bound;
//! * `all-cameras-dark`: every camera sees nothing for 2 s; the output stops within
//!   `lost_timeout_ms` plus one frame, comes back within 3 frames of the light's return, with the
//!   reset counter incremented;
//! * `moving-reflections`: two bright lights that are not the drone move through the room for the
//!   whole flight; no estimate is off by more than the bound;
//! * `camera-clock-jumps`, `duplicated-frames`: one camera's capture times jump 1 s back and
//!   later 1 s forward, or every frame arrives twice; the output has no gap, no estimate is off
//!   by more than the bound, and the filter is not restarted (the reset counter stays);
//! * `reordered-frames`: one camera's frames arrive in swapped pairs; at most every other
//!   estimate of that time comes a frame late, nothing is off by more than the bound, no
//!   restart.

use std::path::Path;

use super::{Verdict, ERROR_BOUND_M};

use nalgebra::Vector3;

use crate::closed_loop::{ClosedLoopOptions, FrameOutcome};
use crate::render::LightInstance;
use crate::scenario::Scenario;

/// The daemon's `lost_timeout_ms` in the SITL's config, microseconds.
const LOST_TIMEOUT_US: u64 = 200_000;

/// What is done to the cameras during a flight.
#[derive(Debug, Clone, Default)]
pub struct Injection {
    /// `(camera, from_s, to_s)`: the camera sees nothing in `[from, to)`; `None` for every camera.
    pub dark: Vec<(Option<usize>, f64, f64)>,
    /// Bright lights that are not the drone, moving on circles through the room.
    pub reflections: usize,
    /// `(camera, from_s, to_s, offset_us)`: the camera's capture times are off by `offset_us`
    /// in `[from, to)` (its clock jumped).
    pub clock_jumps: Vec<(usize, f64, f64, i64)>,
    /// `(camera, from_s, to_s)`: the camera's frames reach the daemon in swapped pairs (each
    /// even frame after the odd one that follows it).
    pub reordered: Vec<(usize, f64, f64)>,
    /// `(camera, from_s, to_s)`: each of the camera's frames is sent twice.
    pub duplicated: Vec<(usize, f64, f64)>,
    /// `(from_s, to_s)`: the MAVLink link between the daemon and the autopilot is cut, both
    /// ways (a cable pulled, a radio out of range).
    pub link_cut: Vec<(f64, f64)>,
}

fn within(w: &[(usize, f64, f64)], i: usize, t: f64) -> bool {
    w.iter().any(|(c, a, b)| *c == i && t >= *a && t < *b)
}

impl Injection {
    /// Whether the MAVLink link is cut at `t` seconds.
    pub fn link_cut(&self, t: f64) -> bool {
        self.link_cut.iter().any(|(a, b)| t >= *a && t < *b)
    }

    /// Camera `i`'s capture time for a frame taken at `t_us` (`t` seconds).
    pub fn timestamp_us(&self, i: usize, t: f64, t_us: u64) -> u64 {
        let off: i64 = self
            .clock_jumps
            .iter()
            .filter(|(c, a, b, _)| *c == i && t >= *a && t < *b)
            .map(|j| j.3)
            .sum();
        t_us.saturating_add_signed(off)
    }

    /// Whether camera `i`'s frames are sent in swapped pairs at `t`.
    pub fn reordered(&self, i: usize, t: f64) -> bool {
        within(&self.reordered, i, t)
    }

    /// Whether camera `i`'s frames are sent twice at `t`.
    pub fn duplicated(&self, i: usize, t: f64) -> bool {
        within(&self.duplicated, i, t)
    }

    /// Whether camera `i` sees nothing at `t`.
    pub fn dark(&self, i: usize, t: f64) -> bool {
        self.dark
            .iter()
            .any(|(c, a, b)| c.is_none_or(|c| c == i) && t >= *a && t < *b)
    }

    /// The moving reflections at `t`, as bright as the drone's light (`flux`).
    pub fn extra_lights(&self, t: f64, flux: f64) -> Vec<LightInstance> {
        (0..self.reflections)
            .map(|k| {
                // Circles of 1.2 and 1.6 m radius about the room's vertical axis, 0.4 and 1.8 m
                // high, at 0.5 rad/s in opposite senses: they cross the drone's path and the
                // cameras' lines of sight to it.
                let (r, z, w) = if k % 2 == 0 {
                    (1.2, 0.4, 0.5)
                } else {
                    (1.6, 1.8, -0.5)
                };
                let a = w * t + k as f64;
                let p = Vector3::new(r * a.cos(), r * a.sin(), z);
                LightInstance::still(p, 0.01, flux)
            })
            .collect()
    }
}

/// One case of the suite.
pub struct Case {
    pub name: &'static str,
    pub scenario: &'static str,
    pub duration_s: f64,
    pub expectation: &'static str,
    pub injection: Injection,
    judge: fn(&[FrameOutcome], f64) -> Result<String, String>,
}

fn worst_error(o: &[FrameOutcome]) -> f64 {
    o.iter()
        .filter(|f| f.vision && f.t_us >= 1_000_000)
        .map(|f| f.error_m)
        .fold(0.0, f64::max)
}

fn judge_one_dark(o: &[FrameOutcome], _rate: f64) -> Result<String, String> {
    let gaps = o
        .iter()
        .filter(|f| f.t_us >= 1_000_000 && !f.vision)
        .count();
    let worst = worst_error(o);
    let dark: Vec<&FrameOutcome> = o
        .iter()
        .filter(|f| (4_000_000..9_000_000).contains(&f.t_us) && f.vision)
        .collect();
    let worst_dark = dark.iter().map(|f| f.error_m).fold(0.0, f64::max);
    let m = format!(
        "{gaps} frames without an estimate after 1 s; worst error {:.2} mm ({:.2} mm while dark)",
        worst * 1e3,
        worst_dark * 1e3
    );
    if gaps == 0 && worst <= ERROR_BOUND_M {
        Ok(m)
    } else {
        Err(m)
    }
}

fn judge_all_dark(o: &[FrameOutcome], rate: f64) -> Result<String, String> {
    let frame_us = (1e6 / rate) as u64;
    let (dark_from, dark_to) = (5_000_000u64, 7_000_000u64);
    let last_before = o
        .iter()
        .filter(|f| f.vision && f.t_us < dark_to)
        .map(|f| f.t_us)
        .max()
        .unwrap_or(0);
    let first_after = o.iter().find(|f| f.vision && f.t_us >= dark_to);
    let reset_before = o
        .iter()
        .rev()
        .find(|f| f.vision && f.t_us < dark_from)
        .map(|f| f.reset_counter)
        .unwrap_or(0);
    let worst = worst_error(o);
    let stop_ok = last_before <= dark_from + LOST_TIMEOUT_US + frame_us;
    let Some(first) = first_after else {
        return Err(format!(
            "output never came back (last estimate at {:.3} s)",
            last_before as f64 * 1e-6
        ));
    };
    let back_frames = (first.t_us - dark_to) / frame_us;
    let m = format!(
        "last estimate at {:.3} s, back {back_frames} frames after the light at {:.3} s, reset counter {reset_before} -> {}, worst error {:.2} mm",
        last_before as f64 * 1e-6,
        first.t_us as f64 * 1e-6,
        first.reset_counter,
        worst * 1e3
    );
    if stop_ok && back_frames <= 3 && first.reset_counter != reset_before && worst <= ERROR_BOUND_M
    {
        Ok(m)
    } else {
        Err(m)
    }
}

/// How often the reset counter changed between successive estimates after the first second.
fn reset_changes(o: &[FrameOutcome]) -> usize {
    let resets: Vec<u8> = o
        .iter()
        .filter(|f| f.vision && f.t_us >= 1_000_000)
        .map(|f| f.reset_counter)
        .collect();
    resets.windows(2).filter(|w| w[0] != w[1]).count()
}

/// No frame without an estimate after the first second, none beyond the bound, and the reset
/// counter never moves (the filter is not restarted by one camera's trouble).
fn judge_steady(o: &[FrameOutcome], _rate: f64) -> Result<String, String> {
    let flown: Vec<&FrameOutcome> = o.iter().filter(|f| f.t_us >= 1_000_000).collect();
    let gaps = flown.iter().filter(|f| !f.vision).count();
    let worst = worst_error(o);
    let moved = reset_changes(o);
    let m = format!(
        "{gaps} of {} frames without an estimate after 1 s; worst error {:.2} mm; reset counter changed {moved} times",
        flown.len(),
        worst * 1e3
    );
    if gaps == 0 && worst <= ERROR_BOUND_M && moved == 0 {
        Ok(m)
    } else {
        Err(m)
    }
}

/// Camera 0's frames in swapped pairs 3-6 s: the daemon cannot tell a held-back frame from a
/// skipped one until that camera's next frame arrives, so in lockstep every other estimate in
/// the window comes one frame late (at most half); outside it no gap; nothing beyond the bound;
/// no filter restart.
fn judge_reordered(o: &[FrameOutcome], rate: f64) -> Result<String, String> {
    let (from, to) = (3_000_000u64, 6_000_000u64);
    let frame_us = (1e6 / rate) as u64;
    let window: Vec<&FrameOutcome> = o.iter().filter(|f| (from..to).contains(&f.t_us)).collect();
    let late = window.iter().filter(|f| !f.vision).count();
    let outside_gaps = o
        .iter()
        .filter(|f| f.t_us >= 1_000_000 && !(from..to + frame_us).contains(&f.t_us) && !f.vision)
        .count();
    let worst = worst_error(o);
    let moved = reset_changes(o);
    let m = format!(
        "{late} of {} estimates in the window a frame late, {outside_gaps} gaps outside it; worst error {:.2} mm; reset counter changed {moved} times",
        window.len(),
        worst * 1e3
    );
    if late * 2 <= window.len() && outside_gaps == 0 && worst <= ERROR_BOUND_M && moved == 0 {
        Ok(m)
    } else {
        Err(m)
    }
}

fn judge_reflections(o: &[FrameOutcome], _rate: f64) -> Result<String, String> {
    let flown: Vec<&FrameOutcome> = o.iter().filter(|f| f.t_us >= 1_000_000).collect();
    let with = flown.iter().filter(|f| f.vision).count();
    let beyond = flown
        .iter()
        .filter(|f| f.vision && f.error_m > ERROR_BOUND_M)
        .count();
    let worst = worst_error(o);
    let m = format!(
        "{beyond} estimates beyond {:.0} mm; worst {:.2} mm; estimates for {with} of {} frames",
        ERROR_BOUND_M * 1e3,
        worst * 1e3,
        flown.len()
    );
    if beyond == 0 {
        Ok(m)
    } else {
        Err(m)
    }
}

/// The MAVLink link cut 3-8 s: the autopilot notices (its failsafe within a second), nothing
/// sent over the cut link arrives late, the estimates come back within 3 frames of the link and
/// then without a gap, every one within the bound, the autopilot's own estimate back within the
/// bound a second after, and the reset counter never moves (the room frame did not jump).
fn judge_link_cut(o: &[FrameOutcome], rate: f64) -> Result<String, String> {
    let (from, to) = (3_000_000u64, 8_000_000u64);
    let frame_us = (1e6 / rate) as u64;
    let in_cut_received = o
        .iter()
        .filter(|f| (from..to).contains(&f.t_us) && f.vision)
        .count();
    let failsafe_at = o
        .iter()
        .find(|f| f.t_us >= from && f.failsafe)
        .map(|f| f.t_us);
    let first_after = o.iter().find(|f| f.t_us >= to && f.vision).map(|f| f.t_us);
    let Some(back) = first_after else {
        return Err("no estimate reached the autopilot after the link came back".into());
    };
    let gaps_after = o.iter().filter(|f| f.t_us > back && !f.vision).count();
    let autopilot_worst = o
        .iter()
        .filter(|f| f.t_us >= to + 1_000_000)
        .map(|f| f.autopilot_error_m)
        .fold(0.0, f64::max);
    let worst = worst_error(o);
    let moved = reset_changes(o);
    let m = format!(
        "failsafe at {}, {in_cut_received} estimates over the cut link, back {} frames after it, {gaps_after} gaps after; worst error {:.2} mm; autopilot's own estimate within {:.2} mm from 1 s after; reset counter changed {moved} times",
        failsafe_at.map_or("never".into(), |t| format!("{:.2} s", t as f64 * 1e-6)),
        (back - to) / frame_us,
        worst * 1e3,
        autopilot_worst * 1e3
    );
    let noticed = failsafe_at.is_some_and(|t| t <= from + 1_000_000);
    if noticed
        && in_cut_received == 0
        && back - to <= 3 * frame_us
        && gaps_after == 0
        && worst <= ERROR_BOUND_M
        && autopilot_worst <= ERROR_BOUND_M
        && moved == 0
    {
        Ok(m)
    } else {
        Err(m)
    }
}

/// Every case, in the order they run.
pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "one-camera-dark",
            scenario: "four-camera.toml",
            duration_s: 12.0,
            expectation: "camera 0 of 4 dark 4-9 s: no gap in the output, every estimate within 10 mm",
            injection: Injection {
                dark: vec![(Some(0), 4.0, 9.0)],
                ..Injection::default()
            },
            judge: judge_one_dark,
        },
        Case {
            name: "all-cameras-dark",
            scenario: "paper.toml",
            duration_s: 10.0,
            expectation: "every camera dark 5-7 s: output stops within lost_timeout_ms (200 ms) + 1 frame, back within 3 frames, reset counter incremented",
            injection: Injection {
                dark: vec![(None, 5.0, 7.0)],
                ..Injection::default()
            },
            judge: judge_all_dark,
        },
        Case {
            name: "moving-reflections",
            scenario: "paper.toml",
            duration_s: 10.0,
            expectation: "two moving lights as bright as the drone's all flight: no estimate beyond 10 mm",
            injection: Injection {
                reflections: 2,
                ..Injection::default()
            },
            judge: judge_reflections,
        },
        Case {
            name: "camera-clock-jumps",
            scenario: "four-camera.toml",
            duration_s: 11.0,
            expectation: "camera 0 of 4 stamps its frames 1 s early 3-5 s, 1 s late 6-8 s: no gap, every estimate within 10 mm, no filter restart",
            injection: Injection {
                clock_jumps: vec![(0, 3.0, 5.0, -1_000_000), (0, 6.0, 8.0, 1_000_000)],
                ..Injection::default()
            },
            judge: judge_steady,
        },
        Case {
            name: "reordered-frames",
            scenario: "four-camera.toml",
            duration_s: 8.0,
            expectation: "camera 0 of 4 sends its frames in swapped pairs 3-6 s: at most every other estimate in the window one frame late (the held frame's group waits for that camera's next frame), no gap outside it, every estimate within 10 mm, no filter restart",
            injection: Injection {
                reordered: vec![(0, 3.0, 6.0)],
                ..Injection::default()
            },
            judge: judge_reordered,
        },
        Case {
            name: "duplicated-frames",
            scenario: "paper.toml",
            duration_s: 8.0,
            expectation: "both cameras send every frame twice 3-6 s: no gap, every estimate within 10 mm, no filter restart",
            injection: Injection {
                duplicated: vec![(0, 3.0, 6.0), (1, 3.0, 6.0)],
                ..Injection::default()
            },
            judge: judge_steady,
        },
        Case {
            name: "link-cut",
            scenario: "paper.toml",
            duration_s: 12.0,
            expectation: "the MAVLink link cut both ways 3-8 s: the autopilot's failsafe within 1 s, nothing from the cut arriving late, estimates back within 3 frames of the link and then without a gap, every one within 10 mm, the autopilot's own estimate within 10 mm from 1 s after, no reset",
            injection: Injection {
                link_cut: vec![(3.0, 8.0)],
                ..Injection::default()
            },
            judge: judge_link_cut,
        },
    ]
}

/// Runs one case (true lenses: the suite tests the daemon, not the calibration).
pub fn run_case(case: &Case, scenarios: &Path, out: &Path) -> anyhow::Result<Verdict> {
    let sc = Scenario::load(&scenarios.join(case.scenario))?;
    let lenses = crate::measure::true_lenses(&sc);
    let setup = crate::measure::prepare(&sc, &lenses)?;
    let s = crate::closed_loop::run(
        &sc,
        &ClosedLoopOptions {
            heading: Default::default(),
            duration: Some(case.duration_s),
            out: out.join(case.name),
            progress: false,
            faults: case.injection.clone(),
            ui: None,
            vrpn: None,
            distributed: None,
        },
        &lenses,
        &setup,
    )?;
    Ok(Verdict::new(
        case.name,
        case.expectation,
        (case.judge)(&s.outcomes, sc.cameras[0].rate_hz),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 12 s at 30 Hz: the link cut 3-8 s, estimates on every other frame, failsafe after 0.5 s.
    fn link_cut_flight() -> Vec<FrameOutcome> {
        (0..360u64)
            .map(|k| {
                let t_us = k * 1_000_000 / 30;
                let cut = (3_000_000..8_000_000).contains(&t_us);
                FrameOutcome {
                    t_us,
                    vision: !cut,
                    error_m: if cut { f64::NAN } else { 0.002 },
                    sigma_m: 0.001,
                    reset_counter: 0,
                    autopilot_error_m: if cut { 0.5 } else { 0.002 },
                    failsafe: (3_500_000..8_000_000).contains(&t_us),
                }
            })
            .collect()
    }

    #[test]
    fn the_link_cut_judge_fails_what_it_should() {
        assert!(judge_link_cut(&link_cut_flight(), 30.0).is_ok());
        // An estimate from the cut delivered late.
        let mut late = link_cut_flight();
        late[120].vision = true;
        late[120].error_m = 0.003;
        assert!(judge_link_cut(&late, 30.0).is_err());
        // The autopilot never noticed.
        let mut unnoticed = link_cut_flight();
        unnoticed.iter_mut().for_each(|f| f.failsafe = false);
        assert!(judge_link_cut(&unnoticed, 30.0).is_err());
        // The output came back with a restart of the filter.
        let mut reset = link_cut_flight();
        reset
            .iter_mut()
            .filter(|f| f.t_us >= 8_000_000)
            .for_each(|f| f.reset_counter = 1);
        assert!(judge_link_cut(&reset, 30.0).is_err());
        // The autopilot's own estimate did not come back.
        let mut lost = link_cut_flight();
        if let Some(f) = lost.last_mut() {
            f.autopilot_error_m = 0.05;
        }
        assert!(judge_link_cut(&lost, 30.0).is_err());
    }
}
