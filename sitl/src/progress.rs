//! Progress of a run: on a terminal a bar with simulated time, real-time factor and the running
//! error; plain log lines every couple of seconds otherwise (CI logs, pipes).

use std::io::IsTerminal;
use std::time::Instant;

pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    label: &'static str,
    total_s: f64,
    start: Instant,
    last_line: Instant,
    enabled: bool,
}

impl Progress {
    /// `enabled = false` prints nothing at all.
    pub fn new(label: &'static str, total_s: f64, enabled: bool) -> Self {
        let bar = (enabled && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new((total_s * 1000.0) as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template("{prefix:>12} {bar:30} {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b.set_prefix(label);
            b
        });
        Self {
            bar,
            label,
            total_s,
            start: Instant::now(),
            last_line: Instant::now(),
            enabled,
        }
    }

    /// Simulated time reached, and the error to show (metres).
    pub fn update(&mut self, sim_s: f64, what: &str, error_m: f64) {
        if !self.enabled {
            return;
        }
        let rtf = sim_s / self.start.elapsed().as_secs_f64().max(1e-9);
        let msg = format!(
            "sim {sim_s:6.2} / {:.1} s  x{rtf:.2} real time  {what} {:.2} mm",
            self.total_s,
            error_m * 1e3
        );
        match &self.bar {
            Some(b) => {
                b.set_position((sim_s * 1000.0) as u64);
                b.set_message(msg);
            }
            None => {
                if self.last_line.elapsed().as_secs_f64() > 2.0 {
                    self.last_line = Instant::now();
                    eprintln!("{}: {msg}", self.label);
                }
            }
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
