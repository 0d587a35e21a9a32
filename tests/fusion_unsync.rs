//! Cameras that are not triggered together: the fuser starts from rays close in time and then
//! fuses every ray alone through the filter, instead of pairing stale rays.

mod common;

use fisheye_mocap::fusion::{Observation, Ray};
use fisheye_mocap::geometry::{RoomDir, RoomPoint};
use fisheye_mocap::pipeline::Fuser;
use nalgebra::Vector3;

#[test]
fn alternating_cameras_give_an_estimate_per_ray() {
    let cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:14550", "");
    let cams: Vec<Vector3<f64>> = cfg
        .cameras()
        .unwrap()
        .iter()
        .map(|c| c.pose.centre.0)
        .collect();
    let mut fuser = Fuser::from_config(&cfg);
    let v = Vector3::new(0.3, -0.2, 0.05);
    let truth = |t: f64| Vector3::new(0.1, -0.2, 1.0) + v * t;
    let mut estimates = Vec::new();
    let n = 180u64;
    for k in 0..n {
        // Camera 0 at 0, 33.3, 66.7 ms...; camera 1 half a period later.
        let t_us = k * 16_667;
        let cam = (k % 2) as usize;
        let p = truth(t_us as f64 * 1e-6);
        let ray = Ray {
            origin: RoomPoint(cams[cam]),
            dir: RoomDir::new_normalize(p - cams[cam]).unwrap(),
            sigma: 2e-4,
        };
        let o = Observation {
            camera: cam,
            capture_us: t_us,
            arrival_us: t_us,
            ray: Some(ray),
        };
        estimates.extend(fuser.push(o, t_us));
    }
    // The last ray's group is still open; every other one gave an estimate.
    assert!(
        estimates.len() as u64 >= n - 3,
        "{} estimates for {n} rays",
        estimates.len()
    );
    assert!(fuser.stats.single_rays > 150, "{:?}", fuser.stats);
    let late: Vec<f64> = estimates
        .iter()
        .filter(|e| e.estimate.capture_us > 1_000_000)
        .map(|e| (e.estimate.position - truth(e.estimate.capture_us as f64 * 1e-6)).norm())
        .collect();
    let worst = late.iter().copied().fold(0.0, f64::max);
    assert!(worst < 3e-3, "worst error {worst} m once settled");
    assert!((estimates.last().unwrap().estimate.velocity - v).norm() < 0.05);
}
