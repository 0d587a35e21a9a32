//! The benches' timer: the median time of one call over repeated batches.

use std::time::Instant;

/// Median seconds per call of `f`: the batch doubles until it takes `batch_s`, then
/// `samples` batches are timed.
pub fn median_secs(batch_s: f64, samples: usize, mut f: impl FnMut()) -> f64 {
    let mut n = 1usize;
    loop {
        let t0 = Instant::now();
        for _ in 0..n {
            f();
        }
        if t0.elapsed().as_secs_f64() > batch_s {
            break;
        }
        n *= 2;
    }
    let mut v: Vec<f64> = (0..samples.max(1))
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..n {
                f();
            }
            t0.elapsed().as_secs_f64() / n as f64
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
