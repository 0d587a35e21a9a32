//! The fault suite (`fisheye-mocap-sitl faults`), issue 12's list of faults, each case judged
//! against what the daemon must then do and printed as one table (case, expectation, measured,
//! pass):
//! * [`flight`]: lockstep closed-loop flights with faults in what the cameras see (dark cameras,
//!   moving reflections, clock jumps, reordered and duplicated frames) and the link cut;
//! * [`binary`]: the daemon binary as users run it, in real time: the frame stream attacked
//!   (garbage, truncated, oversized and wrong-size frames, 100 connections, a slow sender), the
//!   MAVLink link garbled, cut and restored on UDP, TCP and a serial line, the autopilot
//!   rebooting, and every numeric config field out of range.
//!
//! In every case the daemon keeps running, nothing non-finite reaches the autopilot and no
//! estimate is further than [`ERROR_BOUND_M`] from the truth.

pub mod binary;
pub mod flight;

use std::path::PathBuf;

pub use flight::{cases, run_case, Case, Injection};

/// No estimate may be further than this from the truth, metres (the link's default
/// `max_sigma_m`).
pub const ERROR_BOUND_M: f64 = 0.01;

/// The result of one case.
#[derive(Debug, Clone)]
pub struct Verdict {
    pub case: &'static str,
    pub expectation: &'static str,
    pub measured: String,
    pub pass: bool,
}

impl Verdict {
    /// A case's verdict from its judge's answer: what was measured, and whether it passed.
    pub fn new(
        case: &'static str,
        expectation: &'static str,
        judged: Result<String, String>,
    ) -> Self {
        let (pass, measured) = match judged {
            Ok(m) => (true, m),
            Err(m) => (false, m),
        };
        Self {
            case,
            expectation,
            measured,
            pass,
        }
    }
}

/// The verdicts as a Markdown table.
pub fn table(v: &[Verdict]) -> String {
    let mut s = String::from("| case | expectation | measured | pass |\n|---|---|---|---|\n");
    for r in v {
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            r.case,
            r.expectation,
            r.measured,
            if r.pass { "yes" } else { "**no**" }
        ));
    }
    s
}

/// The scenarios shipped with the harness.
pub fn scenario_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios"))
}
