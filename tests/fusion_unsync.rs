//! Cameras that are not triggered together: the fuser starts from rays close in time and then
//! fuses every ray alone through the filter, instead of pairing stale rays.

mod common;

use fisheye_mocap::fusion::{Observation, Ray};
use fisheye_mocap::geometry::{RoomDir, RoomPoint};
use fisheye_mocap::pipeline::Fuser;
use nalgebra::Vector3;

/// The fuser of the test config (with `lost_timeout_ms` if given) and its cameras' centres.
fn setup(lost_timeout_ms: Option<u64>) -> (Fuser, Vec<Vector3<f64>>) {
    let mut cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:14550", "");
    if let Some(ms) = lost_timeout_ms {
        cfg.link.lost_timeout_ms = ms;
    }
    let cams = cfg
        .cameras()
        .unwrap()
        .iter()
        .map(|c| c.pose.centre.0)
        .collect();
    (Fuser::new(&cfg.pipeline_setup().unwrap()), cams)
}

/// Camera `cam`'s observation at `t_us` (arriving then) of a light at `p`.
fn observation(cams: &[Vector3<f64>], cam: usize, t_us: u64, p: Vector3<f64>) -> Observation {
    Observation {
        camera: cam,
        capture_us: t_us,
        arrival_us: t_us,
        ray: Some(Ray {
            origin: RoomPoint(cams[cam]),
            dir: RoomDir::new_normalize(p - cams[cam]).unwrap(),
            sigma: 2e-4,
        }),
        lights: Vec::new(),
        light_flux: Vec::new(),
    }
}

#[test]
fn alternating_cameras_give_an_estimate_per_ray() {
    let (mut fuser, cams) = setup(None);
    let v = Vector3::new(0.3, -0.2, 0.05);
    let truth = |t: f64| Vector3::new(0.1, -0.2, 1.0) + v * t;
    let mut estimates = Vec::new();
    let n = 180u64;
    for k in 0..n {
        // Camera 0 at 0, 33.3, 66.7 ms...; camera 1 half a period later.
        let t_us = k * 16_667;
        let cam = (k % 2) as usize;
        let o = observation(&cams, cam, t_us, truth(t_us as f64 * 1e-6));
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
        .map(|e| (e.estimate.position.0 - truth(e.estimate.capture_us as f64 * 1e-6)).norm())
        .collect();
    let worst = late.iter().copied().fold(0.0, f64::max);
    assert!(worst < 3e-3, "worst error {worst} m once settled");
    assert!((estimates.last().unwrap().estimate.velocity.0 - v).norm() < 0.05);
}

#[test]
fn one_camera_alone_does_not_hold_the_position_beyond_the_lost_timeout() {
    // Alternating cameras for 1 s, then camera 1 goes dark: camera 0's rays alone constrain
    // only two axes, so after lost_timeout_ms they are no longer fused.
    let (mut fuser, cams) = setup(Some(200));
    let p = Vector3::new(0.1, -0.2, 1.0);
    let mut last_estimate_us = 0;
    for k in 0..180u64 {
        let t_us = k * 16_667;
        let cam = if t_us < 1_000_000 {
            (k % 2) as usize
        } else {
            0
        };
        for e in fuser.push(observation(&cams, cam, t_us, p), t_us) {
            last_estimate_us = e.estimate.capture_us;
        }
    }
    // Camera 1's last ray was at about 0.98 s.
    assert!(
        (1_000_000..=1_200_000).contains(&last_estimate_us),
        "last estimate at {last_estimate_us} us"
    );
    assert!(fuser.stats.single_rays_refused > 50, "{:?}", fuser.stats);
}

#[test]
fn a_group_left_open_through_a_pause_gives_no_estimate_stamped_before_it() {
    // Both cameras together at 60 Hz, then at 1 s only camera 0 reports and every source
    // pauses for 2 s (the fusion node refused both camera nodes, say): the open group waits
    // for the next observation, and closing it then must not send a 2 s old position.
    let (mut fuser, cams) = setup(Some(200));
    let p = Vector3::new(0.1, -0.2, 1.0);
    let obs = |cam: usize, t_us: u64| observation(&cams, cam, t_us, p);
    let mut estimates = Vec::new();
    let mut t_us = 0;
    while t_us < 1_000_000 {
        for cam in 0..2 {
            estimates.extend(fuser.push(obs(cam, t_us), t_us));
        }
        t_us += 16_667;
    }
    let before = estimates.len();
    assert!(before > 50, "{before} estimates before the pause");
    let paused_at = t_us;
    estimates.extend(fuser.push(obs(0, paused_at), paused_at));
    let back = paused_at + 2_000_000;
    for k in 0..5 {
        let t = back + k * 16_667;
        for cam in 0..2 {
            estimates.extend(fuser.push(obs(cam, t), t));
        }
    }
    let old: Vec<u64> = estimates[before..]
        .iter()
        .map(|e| e.estimate.capture_us)
        .filter(|t| *t < back)
        .collect();
    assert!(
        old.is_empty(),
        "estimates stamped before the pause ended: {old:?}"
    );
    assert_eq!(fuser.stats.stale_groups, 1, "{:?}", fuser.stats);
    assert!(estimates.len() > before, "estimates after the pause");
}
