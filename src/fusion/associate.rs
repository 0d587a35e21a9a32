//! Grouping the rays of several cameras by capture time, and rejecting the ray that disagrees.
//!
//! Each camera reports every processed frame as an [`Observation`] (with or without a ray), so a
//! group is complete as soon as every camera that is awaited has reported for that instant;
//! otherwise it is closed when an observation arrives `timeout_us` of capture time later. A
//! camera is awaited for an instant unless it has already reported a later one (its frame for
//! it was skipped or comes out of order) or it has reported nothing for `AWAIT_PERIODS` of its
//! own frame interval before that instant (it stopped, or its clock jumped away): one camera's
//! trouble does not hold every estimate back by the timeout. A closed group with
//! at least two rays is triangulated; when the rays miss each other beyond the gate and there
//! are three or more, the ray whose removal leaves the most consistent set is dropped (and
//! counted), repeatedly, as long as two remain.

use super::triangulate::{triangulate, Fix, Ray, TriangulationError, TriangulationParams};

/// What one camera saw in one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub camera: usize,
    /// Capture time, microseconds, on the source's clock.
    pub capture_us: u64,
    /// The daemon's clock when the frame arrived, microseconds.
    pub arrival_us: u64,
    /// The tracked light's ray (one light on the vehicle).
    pub ray: Option<Ray>,
    /// With a constellation: the ray of every blob that is not a static light (which LED each
    /// is, fusion finds out); empty otherwise.
    pub lights: Vec<Ray>,
    /// Each of `lights`' blob flux, electrons (empty when not known): several vehicles'
    /// sharing out tells a merged blob by it.
    pub light_flux: Vec<f64>,
}

/// A closed group, triangulated or not.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupResult {
    pub capture_us: u64,
    pub arrival_us: u64,
    /// Cameras whose rays entered the fix.
    pub cameras: Vec<usize>,
    pub fix: Result<Fix, TriangulationError>,
    /// Rays dropped as outliers.
    pub rejected: usize,
    /// Every ray of the group, with its camera.
    pub rays: Vec<(usize, Ray)>,
    /// With a constellation: each camera's rays of its blobs.
    pub lights: Vec<super::CameraRays>,
    /// Every camera that reported for the group (with a ray or not), in camera order.
    pub reported: Vec<usize>,
    /// Each of `lights`' blob fluxes, in the same order (empty where not known).
    pub light_flux: Vec<Vec<f64>>,
}

#[derive(Debug, Clone)]
struct Group {
    capture_us: u64,
    arrival_us: u64,
    obs: Vec<Observation>,
}

/// A camera is no longer awaited once it has been silent this many of its frame intervals.
const AWAIT_PERIODS: f64 = 2.5;

/// What the associator knows of one camera's clock.
#[derive(Debug, Clone, Copy, Default)]
struct CameraClock {
    /// Latest capture time reported.
    latest_us: Option<u64>,
    /// Its last positive interval between successive capture times.
    interval_us: Option<u64>,
    /// Its clock jumped (ahead beyond its frame interval and the timeout, or back beyond the
    /// timeout) and it has not shared a group with another camera since: its capture times do
    /// not age the other cameras' groups.
    out_of_step: bool,
}

/// Collects observations into groups.
#[derive(Debug, Clone)]
pub struct Associator {
    cameras: usize,
    window_us: u64,
    timeout_us: u64,
    params: TriangulationParams,
    open: Vec<Group>,
    clocks: Vec<CameraClock>,
}

impl Associator {
    pub fn new(
        cameras: usize,
        window_us: u64,
        timeout_us: u64,
        params: TriangulationParams,
    ) -> Self {
        Self {
            cameras,
            window_us,
            timeout_us,
            params,
            open: Vec::new(),
            clocks: vec![CameraClock::default(); cameras],
        }
    }

    /// Whether camera `c` is still expected to report for a group at `capture_us`.
    fn awaited(&self, c: usize, capture_us: u64) -> bool {
        let Some(k) = self.clocks.get(c) else {
            return false;
        };
        let Some(latest) = k.latest_us else {
            // Never heard from: waited for until the timeout.
            return true;
        };
        if latest > capture_us.saturating_add(self.window_us) {
            return false;
        }
        let silent = capture_us.saturating_sub(latest) as f64;
        match k.interval_us {
            Some(i) => silent <= AWAIT_PERIODS * i as f64,
            // Its interval not known yet (one frame so far): waited for until the timeout.
            None => true,
        }
    }

    fn note_clock(&mut self, o: &Observation) {
        let Some(k) = self.clocks.get_mut(o.camera) else {
            return;
        };
        match k.latest_us {
            Some(l) if o.capture_us > l => {
                let step = o.capture_us - l;
                if let Some(i) = k.interval_us {
                    if step as f64 > AWAIT_PERIODS * i as f64 + self.timeout_us as f64 {
                        k.out_of_step = true;
                    }
                }
                k.interval_us = Some(step);
                k.latest_us = Some(o.capture_us);
            }
            // Its clock went back further than any reordering: a restart, follow it.
            Some(l) if l - o.capture_us > self.timeout_us => {
                k.latest_us = Some(o.capture_us);
                k.out_of_step = true;
            }
            Some(_) => {}
            None => k.latest_us = Some(o.capture_us),
        }
    }

    /// Adds an observation; returns the groups it closed, oldest first.
    pub fn push(&mut self, o: Observation) -> Vec<GroupResult> {
        let mut out = Vec::new();
        self.note_clock(&o);
        let o_camera = o.camera;
        let newest = o.capture_us;
        match self.open.iter_mut().find(|g| {
            g.capture_us.abs_diff(o.capture_us) <= self.window_us
                && !g.obs.iter().any(|x| x.camera == o.camera)
        }) {
            Some(g) => {
                g.arrival_us = g.arrival_us.max(o.arrival_us);
                g.obs.push(o);
                // Cameras grouped together keep one clock.
                for x in &g.obs {
                    if let Some(k) = self.clocks.get_mut(x.camera) {
                        k.out_of_step = false;
                    }
                }
            }
            None => self.open.push(Group {
                capture_us: o.capture_us,
                arrival_us: o.arrival_us,
                obs: vec![o],
            }),
        }
        // Close complete groups, and those older than the timeout before this observation. A
        // group newer than it stays: this observation is a late one (out of order), and the
        // group's cameras are still coming. (A camera whose clock jumped ahead piles up no
        // groups: the others no longer await it, and its own groups go stale one by one; its
        // capture times, out of step, close none of the others' groups, which would otherwise
        // be closed before their cameras are in.)
        let ages_others = self.clocks.get(o_camera).is_some_and(|k| !k.out_of_step);
        let mut i = 0;
        while i < self.open.len() {
            let g = &self.open[i];
            let complete = g.obs.len() >= self.cameras
                || (0..self.cameras)
                    .all(|c| g.obs.iter().any(|x| x.camera == c) || !self.awaited(c, g.capture_us));
            let stale = newest.saturating_sub(g.capture_us) > self.timeout_us
                && (ages_others || g.obs.iter().any(|x| x.camera == o_camera));
            if complete || stale {
                let g = self.open.remove(i);
                out.push(self.close(g));
            } else {
                i += 1;
            }
        }
        out.sort_by_key(|r| r.capture_us);
        out
    }

    fn close(&self, g: Group) -> GroupResult {
        let rays: Vec<(usize, Ray)> = g
            .obs
            .iter()
            .filter_map(|o| o.ray.map(|r| (o.camera, r)))
            .collect();
        let (fix, cameras, rejected) = triangulate_rejecting(rays.clone(), &self.params);
        let mut reported: Vec<usize> = g.obs.iter().map(|o| o.camera).collect();
        reported.sort_unstable();
        let mut with_lights: Vec<Observation> =
            g.obs.into_iter().filter(|o| !o.lights.is_empty()).collect();
        with_lights.sort_by_key(|o| o.camera);
        let light_flux: Vec<Vec<f64>> = with_lights
            .iter_mut()
            .map(|o| std::mem::take(&mut o.light_flux))
            .collect();
        let lights: Vec<super::CameraRays> = with_lights
            .into_iter()
            .map(|o| super::CameraRays {
                camera: o.camera,
                rays: o.lights,
            })
            .collect();
        GroupResult {
            capture_us: g.capture_us,
            arrival_us: g.arrival_us,
            cameras,
            fix,
            rejected,
            rays,
            lights,
            reported,
            light_flux,
        }
    }
}

/// Triangulates `(camera, ray)` pairs; while the rays miss each other beyond the gate, or one
/// ray's residual exceeds `outlier_sigma` of its own sigmas, and three or more remain, drops
/// the ray whose removal leaves the smallest chi-square. Returns the fix,
/// the cameras used and the number of rays dropped.
pub fn triangulate_rejecting(
    mut rays: Vec<(usize, Ray)>,
    params: &TriangulationParams,
) -> (Result<Fix, TriangulationError>, Vec<usize>, usize) {
    let mut rejected = 0;
    loop {
        let just: Vec<Ray> = rays.iter().map(|(_, r)| *r).collect();
        let fix = triangulate(&just, params);
        // A fix of three rays or more with one far beyond its own noise is not trusted either.
        let outlier = match &fix {
            Ok(f) => f
                .residuals
                .iter()
                .zip(&just)
                .any(|(r, ray)| ray.sigma > 0.0 && *r > params.outlier_sigma * ray.sigma),
            Err(_) => false,
        };
        let retry =
            (outlier || matches!(fix, Err(TriangulationError::RaysMiss { .. }))) && rays.len() >= 3;
        if !retry {
            return (fix, rays.iter().map(|(c, _)| *c).collect(), rejected);
        }
        let mut best: Option<(usize, f64)> = None;
        for k in 0..rays.len() {
            let sub: Vec<Ray> = rays
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != k)
                .map(|(_, (_, r))| *r)
                .collect();
            if let Ok(f) = triangulate(&sub, params) {
                if best.is_none_or(|(_, c)| f.chi2 < c) {
                    best = Some((k, f.chi2));
                }
            }
        }
        match best {
            Some((k, _)) => {
                rays.remove(k);
            }
            None => {
                rays.pop();
            }
        }
        rejected += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{RoomDir, RoomPoint};
    use nalgebra::Vector3;

    fn ray(o: [f64; 3], p: [f64; 3]) -> Ray {
        let (o, p) = (Vector3::from(o), Vector3::from(p));
        Ray {
            origin: RoomPoint(o),
            dir: RoomDir::new_normalize(p - o).unwrap(),
            sigma: 1e-3,
        }
    }

    fn obs(camera: usize, t: u64, r: Option<Ray>) -> Observation {
        Observation {
            camera,
            capture_us: t,
            arrival_us: t + 100,
            ray: r,
            lights: Vec::new(),
            light_flux: Vec::new(),
        }
    }

    #[test]
    fn a_ray_far_beyond_its_noise_is_dropped_when_three_remain() {
        let p = Vector3::new(0.2, 0.1, 1.0);
        let origins = [
            [-3.0, 0.0, 1.0],
            [0.0, -3.0, 1.0],
            [3.0, 0.5, 2.5],
            [-2.0, 2.0, 2.5],
        ];
        let mut rays: Vec<(usize, Ray)> = origins
            .iter()
            .enumerate()
            .map(|(i, o)| (i, ray(*o, p.into())))
            .collect();
        // Camera 2 sees the light 3 mm off at 3 m: 1 mrad, 20 sigmas at 0.05 mrad, far inside
        // the 0.5 degree gate.
        for r in rays.iter_mut() {
            r.1.sigma = 5e-5;
        }
        rays[2].1 = Ray {
            sigma: 5e-5,
            ..ray(origins[2], (p + Vector3::new(0.0, 0.003, 0.0)).into())
        };
        let params = TriangulationParams::default();
        let (fix, cams, rejected) = triangulate_rejecting(rays.clone(), &params);
        assert_eq!((cams, rejected), (vec![0, 1, 3], 1));
        assert!((fix.unwrap().position.0 - p).norm() < 1e-9);
        // With two rays left nothing can be dropped: the biased pair still gives a fix.
        let (fix, cams, rejected) = triangulate_rejecting(rays[1..3].to_vec(), &params);
        assert_eq!((cams, rejected), (vec![1, 2], 0));
        assert!(fix.is_ok());
    }

    #[test]
    fn groups_close_when_complete_or_stale_and_outliers_are_dropped() {
        let p = [0.2, 0.1, 1.0];
        let cams = [[-3.0, 0.0, 1.0], [0.0, -4.0, 1.0], [3.0, 3.0, 2.5]];
        let mut a = Associator::new(3, 2_000, 20_000, TriangulationParams::default());
        assert!(a.push(obs(0, 1000, Some(ray(cams[0], p)))).is_empty());
        assert!(a.push(obs(1, 1500, Some(ray(cams[1], p)))).is_empty());
        // The third camera sees a reflection 30 cm away: rejected, fix from the other two.
        let out = a.push(obs(2, 900, Some(ray(cams[2], [0.5, 0.1, 1.0]))));
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].rejected, 1);
        assert_eq!(out[0].cameras, vec![0, 1]);
        let fix = out[0].fix.as_ref().unwrap();
        assert!((fix.position.0 - Vector3::from(p)).norm() < 1e-9);
        // A camera that drops out before its frame interval is known: the group closes on the
        // timeout with two rays.
        assert!(a.push(obs(0, 40_000, Some(ray(cams[0], p)))).is_empty());
        assert!(a.push(obs(1, 40_100, Some(ray(cams[1], p)))).is_empty());
        let out = a.push(obs(0, 80_000, None));
        assert_eq!(out.len(), 1);
        assert!(out[0].fix.is_ok());
        // A single camera cannot triangulate.
        let out = a.push(obs(2, 120_000, None));
        assert_eq!(out.len(), 1);
        assert!(out[0].fix.is_err());
    }

    #[test]
    fn a_camera_out_of_step_holds_no_group_back() {
        let mut a = Associator::new(3, 2_000, 20_000, TriangulationParams::default());
        let p = [0.2, 0.1, 1.0];
        let cams = [[-3.0, 0.0, 1.0], [0.0, -4.0, 1.0], [3.0, 3.0, 2.5]];
        let at = |c: usize, t| obs(c, t, Some(ray(cams[c], p)));
        const T0: u64 = 10_000_000;
        for k in 0..4u64 {
            let t = T0 + k * 33_333;
            for c in 0..3 {
                let _ = a.push(at(c, t));
            }
        }
        // Camera 2's clock jumps 1 s back: the others' groups close as soon as they are in.
        let t = T0 + 4 * 33_333;
        let _ = a.push(at(2, t - 1_000_000));
        assert!(a.push(at(0, t)).is_empty());
        let out = a.push(at(1, t));
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!(out[0].cameras, vec![0, 1]);
        // And 1 s ahead: the same.
        let t = T0 + 5 * 33_333;
        let _ = a.push(at(2, t + 1_000_000));
        assert!(a.push(at(0, t)).is_empty());
        let out = a.push(at(1, t));
        assert!(
            out.iter()
                .any(|g| g.capture_us == t && g.cameras == vec![0, 1]),
            "{out:?}"
        );
        // A frame that comes late, after the next one of its camera: that next one tells that
        // the camera has passed the instant, so the group closes without it; the late frame
        // closes no newer group.
        let mut a = Associator::new(3, 2_000, 20_000, TriangulationParams::default());
        for k in 0..7u64 {
            for c in 0..3 {
                let _ = a.push(at(c, T0 + k * 33_333));
            }
        }
        let (t7, t8) = (T0 + 7 * 33_333, T0 + 8 * 33_333);
        assert!(a.push(at(1, t7)).is_empty());
        assert!(a.push(at(2, t7)).is_empty());
        let out = a.push(at(0, t8));
        assert_eq!((out.len(), out[0].capture_us), (1, t7));
        assert_eq!(out[0].cameras, vec![1, 2]);
        let _ = a.push(at(0, t7));
        // (The late frame's own group goes stale and closes, alone.)
        let out = a.push(at(1, t8));
        assert!(
            out.iter()
                .all(|g| g.capture_us == t7 && g.cameras == vec![0]),
            "frame 8's group closed early: {out:?}"
        );
        let out = a.push(at(2, t8));
        assert!(
            out.iter()
                .any(|g| g.capture_us == t8 && g.cameras.len() == 3),
            "{out:?}"
        );
    }

    #[test]
    fn clocks_at_the_ends_of_the_range_and_jumps_do_not_pile_up_groups() {
        let mut a = Associator::new(3, 2_000, 20_000, TriangulationParams::default());
        let at = |camera, t| Observation {
            camera,
            capture_us: t,
            arrival_us: t,
            ray: None,
            lights: Vec::new(),
            light_flux: Vec::new(),
        };
        // Camera 2's clock is far ahead of the others (or at the end of the range).
        for k in 0..100u64 {
            let t = 1_000_000 + k * 33_333;
            let _ = a.push(at(0, t));
            let _ = a.push(at(1, t));
            let _ = a.push(at(2, u64::MAX - 1_000_000 + k * 10_000));
            assert!(
                a.open.len() <= 3,
                "{} open groups at frame {k}",
                a.open.len()
            );
        }
        let _ = a.push(at(0, u64::MAX));
        let _ = a.push(at(1, 0));
    }

    /// The fault suite's camera-clock-jumps, in every arrival order: camera 0 of 4 stamps its
    /// frames 1 s early, then 1 s late. Whichever camera's observation the fusion thread gets
    /// first, each instant's group closes, with a fix, as soon as the others are in (a camera
    /// 1 s ahead once closed a group "stale" before its cameras were in, and the group of
    /// those that came after waited for a camera that had already reported).
    #[test]
    fn a_jumped_clock_closes_no_group_early_in_any_arrival_order() {
        let p = [0.2, 0.1, 1.0];
        let cams = [
            [-3.0, 0.0, 1.0],
            [0.0, -4.0, 1.0],
            [3.0, 3.0, 2.5],
            [-2.0, 2.0, 2.5],
        ];
        let mut orders = Vec::new();
        for a in 0..4 {
            for b in (0..4).filter(|b| *b != a) {
                for c in (0..4).filter(|c| *c != a && *c != b) {
                    orders.push([a, b, c, 6 - a - b - c]);
                }
            }
        }
        for run in 0..orders.len() {
            let mut a = Associator::new(4, 2_000, 20_000, TriangulationParams::default());
            for k in 0..300u64 {
                let t = k * 1_000_000 / 30;
                // Each instant in another order, each run starting from another.
                let order = orders[(run + k as usize * 7) % orders.len()];
                let mut closed = false;
                for &c in &order {
                    let tc = match (c, t) {
                        (0, 3_000_000..5_000_000) => t - 1_000_000,
                        (0, 6_000_000..8_000_000) => t + 1_000_000,
                        _ => t,
                    };
                    for g in a.push(obs(c, tc, Some(ray(cams[c], p)))) {
                        closed |= g.capture_us == t && g.fix.is_ok() && g.cameras.len() >= 3;
                    }
                }
                assert!(
                    closed || k == 0,
                    "run {run}: the group at {t} us did not close with its order {order:?}"
                );
                assert!(a.open.len() <= 4, "{} open groups at {t} us", a.open.len());
            }
        }
    }
}
