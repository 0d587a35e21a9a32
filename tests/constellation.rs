//! A vehicle carrying four LEDs: the fuser labels the rays, solves the pose and filters the
//! attitude; it starts cold, keeps the pose with LEDs hidden in one camera, and from one
//! camera alone (PnP, held by the filter).

mod common;

use fisheye_mocap::fusion::{Observation, Ray};
use fisheye_mocap::geometry::rotation::rotation_angle;
use fisheye_mocap::geometry::{RoomDir, RoomPoint};
use fisheye_mocap::pipeline::Fuser;
use nalgebra::{Matrix3, Rotation3, Vector3};

/// The LEDs of `sitl/scenarios/paper-6dof.toml` (a 450 mm quadrotor).
const LEDS: [[f64; 3]; 4] = [
    [0.224, 0.0, -0.032],
    [-0.112, 0.16, 0.096],
    [-0.144, -0.16, -0.064],
    [0.032, 0.048, -0.224],
];

/// Body FRD -> room at `t`: yawing at 1 rad/s, tilted 10 degrees.
fn attitude(t: f64) -> Rotation3<f64> {
    let flu_to_frd =
        Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)));
    Rotation3::from_euler_angles(0.17, 0.0, t) * flu_to_frd
}

fn position(t: f64) -> Vector3<f64> {
    Vector3::new(0.3 * (0.5 * t).cos(), 0.3 * (0.5 * t).sin(), 1.0)
}

/// The daemon's fuser on the test config with the constellation, and its cameras' centres.
fn fuser_and_cameras(position_only: bool) -> (Fuser, Vec<Vector3<f64>>) {
    let mut cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:14550", "");
    cfg.fusion.constellation.position_only = position_only;
    cfg.vehicle.light_offset_frd_m = None;
    cfg.vehicle.lights_frd_m = Some(LEDS.to_vec());
    let cams = cfg
        .cameras()
        .unwrap()
        .iter()
        .map(|c| c.pose.centre.0)
        .collect();
    (Fuser::new(&cfg.pipeline_setup().unwrap()), cams)
}

/// Camera `camera` at `origin` seeing `points` (exact rays, 0.2 mrad sigma) at `t_us`.
fn observation(
    camera: usize,
    origin: &Vector3<f64>,
    points: impl Iterator<Item = Vector3<f64>>,
    t_us: u64,
) -> Observation {
    Observation {
        camera,
        capture_us: t_us,
        arrival_us: t_us,
        ray: None,
        lights: points
            .map(|x| Ray {
                origin: RoomPoint(*origin),
                dir: RoomDir::new_normalize(x - origin).unwrap(),
                sigma: 2e-4,
            })
            .collect(),
        light_flux: Vec::new(),
    }
}

#[test]
fn the_pose_is_solved_and_kept_with_hidden_leds_and_one_camera() {
    let (mut fuser, cams) = fuser_and_cameras(false);
    let mut worst = [0.0f64; 3];
    let mut estimates = [0usize; 3];
    let n = 300u64;
    for k in 0..n {
        let t_us = k * 8_333;
        let t = t_us as f64 * 1e-6;
        let (r, p) = (attitude(t), position(t));
        // Phase 0: every LED in both cameras (and a stray light); phase 1: LEDs 1 and 2 hidden
        // from camera 1; phase 2: camera 1 sees nothing.
        let phase = (k * 3 / n) as usize;
        for (c, o) in cams.iter().enumerate() {
            let mut pts: Vec<Vector3<f64>> = LEDS
                .iter()
                .enumerate()
                .filter(|(i, _)| c == 0 || phase == 0 || (phase == 1 && (*i == 0 || *i == 3)))
                .map(|(_, b)| p + r * Vector3::from(*b))
                .collect();
            if c == 0 {
                pts.push(Vector3::new(1.0, 1.0, 0.0));
            }
            let o = observation(c, o, pts.iter().rev().copied(), t_us);
            for e in fuser.push(o, t_us) {
                let a = e
                    .estimate
                    .attitude
                    .expect("an attitude with a constellation");
                assert_eq!(e.estimate.capture_us, t_us);
                let dp = (e.estimate.position.0 - p).norm();
                let da = rotation_angle(&(a.body_to_room * r.inverse())).to_degrees();
                // The first estimates of each phase settle the filter.
                if k % (n / 3) > 20 {
                    worst[phase] = worst[phase].max(dp.max(da * 1e-3));
                    estimates[phase] += 1;
                }
                let sigma = e.estimate.covariance.diagonal().map(f64::sqrt).max();
                assert!(
                    dp < 6.0 * sigma.max(1e-4),
                    "frame {k}: {dp} m, sigma {sigma}"
                );
            }
        }
    }
    for (phase, (w, n)) in worst.iter().zip(&estimates).enumerate() {
        assert!(*n >= 70, "phase {phase}: {n} estimates");
        // Exact rays: the only error is the filter's lag behind the turn.
        assert!(*w < 1e-3, "phase {phase}: worst {w} (m, or degrees / 1000)");
    }
    let b = fuser.body_stats().unwrap();
    assert_eq!(b.cold, 1, "{b:?}");
}

#[test]
fn two_leds_in_two_cameras_give_a_position_only_fix_with_the_attitudes_doubt() {
    use fisheye_mocap::fusion::FixKind;
    let (mut fuser, cams) = fuser_and_cameras(true);
    let mut kinds = Vec::new();
    // One second with every LED in both cameras, then 0.15 s (18 frames at 120 Hz) with LED
    // 0 in camera 0 and LED 2 in camera 1 only: two rays, no pose; then every LED again.
    for k in 0..160u64 {
        let t_us = k * 8_333;
        let t = t_us as f64 * 1e-6;
        let (r, p) = (attitude(t), position(t));
        let hidden = (120..138).contains(&k);
        for (c, o) in cams.iter().enumerate() {
            let seen = LEDS
                .iter()
                .enumerate()
                .filter(|(i, _)| !hidden || *i == 2 * c)
                .map(|(_, b)| p + r * Vector3::from(*b));
            let o = observation(c, o, seen, t_us);
            for e in fuser.push(o, t_us) {
                let est = e.estimate;
                kinds.push((k, est.kind));
                if hidden {
                    assert_eq!(est.kind, FixKind::PositionOnly, "frame {k}");
                    let raw = e.raw().expect("the fix behind it");
                    assert_eq!(raw.rays, 2);
                    // The raw fix: the centre of gravity from two rays and the predicted
                    // attitude, its covariance holding the attitude's doubt.
                    let fix = e.fix.as_ref().unwrap();
                    let d = fix.position.0 - p;
                    let nees = d.dot(&(fix.covariance.try_inverse().unwrap() * d));
                    assert!(d.norm() < 5e-3, "frame {k}: {} m off", d.norm());
                    assert!(nees < 16.0, "frame {k}: NEES {nees}");
                    assert!(est.attitude.is_some());
                } else if k > 5 {
                    assert_eq!(est.kind, FixKind::Pose, "frame {k}");
                }
            }
        }
    }
    // The attitude's doubt grows as dt^1.5 with the filter's
    // angular acceleration noise (20 rad/s^2 by default); the fixes stop when it passes 10
    // degrees (7 frames, 58 ms, here), and the rest of the hidden span has none.
    let only: Vec<u64> = kinds
        .iter()
        .filter(|(_, k)| *k == FixKind::PositionOnly)
        .map(|(f, _)| *f)
        .collect();
    assert!(only.len() >= 5, "{only:?}");
    assert!(
        only.iter().enumerate().all(|(i, f)| *f == 120 + i as u64),
        "{only:?}"
    );
    let b = fuser.body_stats().unwrap();
    assert_eq!(b.position_only as usize, only.len(), "{b:?}");
}

/// A frame's fix in the hidden second: frame, kind, the raw fix's error (m), its NEES.
type HiddenFix = (u64, fisheye_mocap::fusion::FixKind, Option<f64>, f64);

/// One second of LEDs 0 (camera 0) and 2 (camera 1) only, after one with every LED, with the
/// autopilot's attitude fed at 50 Hz, `yaw_error_deg` off the truth: the fixes of that second
/// and the fuser's counters.
fn hidden_second_with_autopilot_attitude(
    yaw_error_deg: f64,
) -> (Vec<HiddenFix>, fisheye_mocap::pipeline::BodyStats) {
    use fisheye_mocap::fusion::external_attitude::{AttitudeFeed, AttitudeSample};
    let (mut fuser, cams) = fuser_and_cameras(false);
    let feed = std::sync::Arc::new(AttitudeFeed::new());
    fuser.use_autopilot_attitude(feed.clone());
    let off = Rotation3::from_euler_angles(0.0, 0.0, yaw_error_deg.to_radians());
    let mut out = Vec::new();
    for k in 0..240u64 {
        let t_us = k * 8_333;
        let t = t_us as f64 * 1e-6;
        let (r, p) = (attitude(t), position(t));
        // ATTITUDE at 50 Hz, the newest up to this frame's time.
        let ap_us = t_us / 20_000 * 20_000;
        let ap = ap_us as f64 * 1e-6;
        feed.push(AttitudeSample {
            t_us: ap_us,
            body_to_room: off * attitude(ap),
            rate_body: attitude(ap).inverse() * Vector3::z(),
        });
        let hidden = k >= 120;
        for (c, o) in cams.iter().enumerate() {
            let seen = LEDS
                .iter()
                .enumerate()
                .filter(|(i, _)| !hidden || *i == 2 * c)
                .map(|(_, b)| p + r * Vector3::from(*b));
            for e in fuser.push(observation(c, o, seen, t_us), t_us) {
                if !hidden {
                    continue;
                }
                let (error, nees) = e.fix.as_ref().map_or((None, f64::NAN), |fix| {
                    let d = fix.position.0 - p;
                    (
                        Some(d.norm()),
                        d.dot(&(fix.covariance.try_inverse().unwrap() * d)),
                    )
                });
                out.push((k, e.estimate.kind, error, nees));
            }
        }
    }
    (out, fuser.body_stats().unwrap().clone())
}

#[test]
fn the_autopilots_attitude_gives_position_only_fixes_for_as_long_as_no_pose_can_be_solved() {
    use fisheye_mocap::fusion::FixKind;
    // The autopilot's attitude within its configured doubt (1 degree): a fix in every one of
    // the 120 frames with two rays and no pose, each within 5 mm, its covariance covering it.
    let (fixes, stats) = hidden_second_with_autopilot_attitude(0.5);
    assert_eq!(fixes.len(), 120, "{stats:?}");
    for (k, kind, error, nees) in &fixes {
        assert_eq!(*kind, FixKind::PositionOnly, "frame {k}");
        let error = error.expect("the fix behind it");
        assert!(error < 5e-3, "frame {k}: {error} m off");
        assert!(*nees < 16.0, "frame {k}: NEES {nees}");
    }
    assert_eq!(stats.position_only_autopilot, 120, "{stats:?}");
    assert_eq!(stats.autopilot_disagreed, 0, "{stats:?}");
}

#[test]
fn an_autopilot_attitude_that_disagrees_with_our_poses_is_not_used() {
    // 10 degrees of yaw off (a heading not yet aligned): our poses disagree with it, and the
    // hidden second gets no fix from it (our own prediction's position-only fixes are off).
    let (fixes, stats) = hidden_second_with_autopilot_attitude(10.0);
    assert!(fixes.is_empty(), "{fixes:?}");
    assert!(stats.autopilot_disagreed > 100, "{stats:?}");
    assert_eq!(stats.position_only, 0, "{stats:?}");
}

#[test]
fn a_config_with_a_symmetric_constellation_is_refused_naming_the_field() {
    let mut cfg = common::daemon::config("127.0.0.1:0", "udpout:127.0.0.1:14550", "");
    cfg.vehicle.light_offset_frd_m = None;
    cfg.vehicle.lights_frd_m = Some(vec![
        [0.1, 0.0, 0.0],
        [0.0, 0.1, 0.0],
        [-0.1, 0.0, 0.0],
        [0.0, -0.1, 0.0],
    ]);
    let text = toml::to_string(&cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("square.toml");
    std::fs::write(&path, text).unwrap();
    let e = fisheye_mocap::config::Config::load(&path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("vehicle.lights_frd_m"), "{e}");
    assert!(e.contains("no symmetry"), "{e}");
    assert!(e.contains("square.toml"), "{e}");
}
