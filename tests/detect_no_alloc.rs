//! Steady-state detection and tracking allocate nothing on the heap.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::spots::{render, Spot};
use fisheye_mocap::detect::{BlobDetector, DetectorParams, Frame, Tracker, TrackerParams};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocs() -> usize {
    ALLOCS.with(|a| a.get())
}

#[test]
fn detection_and_tracking_allocate_nothing_in_steady_state() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let frames: Vec<Frame> = (0..10)
        .map(|k| {
            let mut f = Frame::new();
            let mut spots: Vec<Spot> = (0..6)
                .map(|i| Spot {
                    u: 100.0 + 100.0 * i as f64 + 2.0 * k as f64,
                    v: 400.0 + 30.0 * i as f64,
                    sigma: 1.2,
                    peak: 180.0,
                })
                .collect();
            // And two lights 4.5 px apart, one blob above the threshold: split into two.
            for du in [0.0, 4.5] {
                spots.push(Spot {
                    u: 300.0 + du + 2.0 * k as f64,
                    v: 200.0,
                    sigma: 1.0,
                    peak: 120.0,
                });
            }
            render(&mut f, 800, 800, &spots, 10.0, 2.0, &mut rng);
            f.timestamp_us = k * 10_000;
            f
        })
        .collect();
    let mut det = BlobDetector::new(DetectorParams {
        gaussian_fit: true,
        ..DetectorParams::default()
    });
    let mut tracker = Tracker::new(TrackerParams::default(), DetectorParams::default(), vec![]);
    // Warm up: buffers grow to their working size.
    for f in &frames[..3] {
        let _ = det.detect(f, None).len();
        let _ = tracker.update(f);
    }
    let before = allocs();
    let mut seen = 0;
    for f in &frames[3..] {
        seen += det.detect(f, None).len();
        let _ = tracker.update(f);
    }
    let after = allocs();
    assert_eq!(seen, 8 * 7, "the six lights and the merged pair split");
    assert_eq!(
        after - before,
        0,
        "{} heap allocations in steady state",
        after - before
    );
}
