//! The cold start of a rigid body from whatever rays there are: hypothesise and verify.
//!
//! Without a prediction, every three rays (of any cameras: one camera that resolves three LEDs,
//! or LEDs seen by two cameras, or one LED in each of three) and every ordered choice of three
//! LEDs for them is a hypothesis; [`super::gp3p`] gives its poses (up to eight), and each pose
//! is verified against every ray of every camera by the labelling that tracking uses
//! ([`associate_predicted`], merged blobs included). The pose that explains the most rays, then
//! with the smallest sum of squared normalised angles, wins: random sample consensus (Fischler
//! and Bolles, "Random sample consensus", CACM 24(6), 1981), here exhaustive in a fixed order
//! rather than random, so that a frame always gives the same answer, and bounded:
//! * at most [`AssociationParams::max_minimal_solves`] minimal solves per frame;
//! * a pair of rays is only tried for a pair of LEDs when the rays pass within the LEDs'
//!   distance of each other ([`gp3p::depth_interval`]), which leaves few hypotheses between
//!   two cameras.
//!
//! A pose is only a candidate when it explains at least [`MIN_EXPLAINED`] rays: the three that
//! made it cannot verify it. The best few distinct ones are returned: with few blobs (two LEDs
//! merged in each camera) the rays can fit two poses, and a wrong one would start the filters
//! where tracking cannot recover, so the caller refines each and refuses a start that two fit
//! alike.

use nalgebra::{Rotation3, Vector3};

use super::constellation::{
    angle_to, associate_predicted, AssociationParams, CameraRays, Constellation,
};
use super::gp3p::{self, RayLine};

/// Rays a cold hypothesis must explain (its own three and at least one other).
pub const MIN_EXPLAINED: usize = 4;

/// The best pose found, what it explains, and the work it took.
#[derive(Debug, Clone, PartialEq)]
pub struct Hypothesis {
    pub body_to_room: Rotation3<f64>,
    /// The centre of gravity, room frame.
    pub position: Vector3<f64>,
    /// Rays it labels (of every camera, merged blobs counted).
    pub explained: usize,
    /// Sum of the labelled rays' squared angles to what they see, in their sigmas.
    pub cost: f64,
}

/// What a search found, and how many minimal solves it ran.
#[derive(Debug, Clone, PartialEq)]
pub struct Search {
    /// The distinct poses that explained [`MIN_EXPLAINED`] rays or more, best first, at most
    /// [`MAX_CANDIDATES`]: the caller refines them and refuses the start when two fit as well
    /// (with few blobs, two LEDs merged in each camera, the rays can fit two poses).
    pub candidates: Vec<Hypothesis>,
    pub solves: usize,
}

/// The pose that explains the most rays; see the module's doc.
pub fn search(cams: &[CameraRays], c: &Constellation, params: &AssociationParams) -> Search {
    let rays: Vec<(usize, RayLine)> = cams
        .iter()
        .enumerate()
        .flat_map(|(ci, cr)| {
            cr.rays.iter().map(move |r| {
                (
                    ci,
                    RayLine {
                        origin: r.origin.0,
                        dir: *r.dir.as_vector(),
                    },
                )
            })
        })
        .collect();
    let total = rays.len();
    let mut out = Search {
        candidates: Vec::new(),
        solves: 0,
    };
    if total < 3 {
        return out;
    }
    // The body points a ray can see: each LED, then the mean of each pair of LEDs (their blob
    // when they merge in a camera), with the LEDs they stand for. Hypotheses on single LEDs
    // come first: they are exact.
    let leds = c.lights();
    let mut points: Vec<(Vector3<f64>, u32)> =
        leds.iter().enumerate().map(|(i, b)| (*b, 1 << i)).collect();
    for i in 0..leds.len() {
        for j in i + 1..leds.len() {
            points.push(((leds[i] + leds[j]) / 2.0, (1 << i) | (1 << j)));
        }
    }
    let n = points.len();
    let range = (params.min_range_m, params.max_range_m);
    // Whether rays a, b can see points i, j: `reach[a][b][i][j]`, computed once.
    let mut reach = vec![vec![vec![vec![None::<bool>; n]; n]; total]; total];
    let mut can = |a: usize, b: usize, i: usize, j: usize| -> bool {
        if points[i].1 & points[j].1 != 0 {
            return false;
        }
        *reach[a][b][i][j].get_or_insert_with(|| {
            let d = (points[i].0 - points[j].0).norm();
            gp3p::depth_interval(&rays[a].1, &rays[b].1, d, range).is_some()
                && gp3p::depth_interval(&rays[b].1, &rays[a].1, d, range).is_some()
        })
    };
    // Triplets of points: single LEDs only first, then with merged pairs.
    let mut triplets: Vec<[usize; 3]> = Vec::new();
    for merged in [false, true] {
        for i in 0..n {
            for j in (0..n).filter(|&j| j != i) {
                for l in (0..n).filter(|&l| l != i && l != j) {
                    let m = points[i].1 | points[j].1 | points[l].1;
                    let singles = [i, j, l].iter().all(|&x| x < leds.len());
                    let disjoint = m.count_ones()
                        == points[i].1.count_ones()
                            + points[j].1.count_ones()
                            + points[l].1.count_ones();
                    if disjoint && singles != merged {
                        triplets.push([i, j, l]);
                    }
                }
            }
        }
    }
    let mut found: Vec<Hypothesis> = Vec::new();
    'search: for &[i, j, l] in &triplets {
        for a in 0..total {
            for b in a + 1..total {
                if !can(a, b, i, j) {
                    continue;
                }
                for k in b + 1..total {
                    if !can(a, k, i, l) || !can(b, k, j, l) {
                        continue;
                    }
                    if out.solves >= params.max_minimal_solves {
                        break 'search;
                    }
                    out.solves += 1;
                    let poses = gp3p::solve(
                        &[rays[a].1, rays[b].1, rays[k].1],
                        &[points[i].0, points[j].0, points[l].0],
                        range,
                    );
                    for (r, t) in poses {
                        let labelled = associate_predicted(cams, c, &r, &t, params);
                        let explained = labelled.rays.len();
                        if explained < MIN_EXPLAINED {
                            continue;
                        }
                        let cost: f64 = labelled
                            .rays
                            .iter()
                            .map(|lr| {
                                let p = t + r * labelled.points[lr.light];
                                (angle_to(&lr.ray, &p) / lr.ray.sigma).powi(2)
                            })
                            .sum();
                        found.push(Hypothesis {
                            body_to_room: r,
                            position: t,
                            explained,
                            cost,
                        });
                    }
                }
            }
        }
    }
    // The most rays explained, then the smallest cost; near-duplicates (the same pose from
    // other rays) once.
    found.sort_by(|a, b| {
        b.explained
            .cmp(&a.explained)
            .then(a.cost.total_cmp(&b.cost))
    });
    for h in found {
        if out.candidates.len() >= MAX_CANDIDATES {
            break;
        }
        if !out.candidates.iter().any(|c| near(c, &h)) {
            out.candidates.push(h);
        }
    }
    out
}

/// Candidates a search returns at most, best first.
pub const MAX_CANDIDATES: usize = 6;

/// Two hypotheses that are one pose found twice: within 3 cm and 3 degrees (minimal solutions
/// of one pose from different rays differ by their rays' noise).
fn near(a: &Hypothesis, b: &Hypothesis) -> bool {
    let (d, angle) = pose_difference(
        (&a.body_to_room, &a.position),
        (&b.body_to_room, &b.position),
    );
    d < 0.03 && angle < 3f64.to_radians()
}

/// How far apart two poses `(body_to_room, position)` are: metres, and the angle of the
/// rotation between them, radians.
pub fn pose_difference(
    a: (&Rotation3<f64>, &Vector3<f64>),
    b: (&Rotation3<f64>, &Vector3<f64>),
) -> (f64, f64) {
    (
        (a.1 - b.1).norm(),
        (a.0.inverse() * b.0).scaled_axis().norm(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::Ray;
    use crate::geometry::{RoomDir, RoomPoint};

    const LEDS: [[f64; 3]; 4] = [
        [0.224, 0.0, -0.032],
        [-0.112, 0.16, 0.096],
        [-0.144, -0.16, -0.064],
        [0.032, 0.048, -0.224],
    ];

    fn ray(o: Vector3<f64>, p: Vector3<f64>) -> Ray {
        Ray {
            origin: RoomPoint(o),
            dir: RoomDir::new_normalize(p - o).unwrap(),
            sigma: 2e-4,
        }
    }

    #[test]
    fn one_camera_that_resolves_three_leds_and_another_with_one_blob_give_the_pose() {
        let c = Constellation::new(&LEDS).unwrap();
        let rot = Rotation3::from_euler_angles(0.05, -0.03, 1.3);
        let p = Vector3::new(0.2, -0.1, 1.0);
        let world: Vec<Vector3<f64>> = c.lights().iter().map(|b| p + rot * b).collect();
        let (o1, o2) = (Vector3::new(-4.0, 0.3, 1.2), Vector3::new(0.2, -4.5, 1.1));
        // Camera 1 resolves LEDs 0, 1, 3; camera 2 sees only LED 2 (the others hidden), and a
        // reflection.
        let cams = vec![
            CameraRays {
                camera: 0,
                rays: vec![ray(o1, world[3]), ray(o1, world[0]), ray(o1, world[1])],
            },
            CameraRays {
                camera: 1,
                rays: vec![ray(o2, Vector3::new(1.0, 1.0, 0.0)), ray(o2, world[2])],
            },
        ];
        let params = AssociationParams::default();
        let s = search(&cams, &c, &params);
        let best = s.candidates.first().expect("a pose").clone();
        assert_eq!(best.explained, 4);
        assert!(
            (best.body_to_room.matrix() - rot.matrix()).norm() < 1e-6,
            "{best:?}"
        );
        assert!((best.position - p).norm() < 1e-6);
        assert!(s.solves <= params.max_minimal_solves);
    }

    #[test]
    fn no_pose_is_made_of_rays_that_only_explain_themselves() {
        let c = Constellation::new(&LEDS).unwrap();
        let o = Vector3::new(-4.0, 0.3, 1.2);
        // Three stray lights in one camera: some hypothesis fits them, none is verified.
        let cams = vec![CameraRays {
            camera: 0,
            rays: vec![
                ray(o, Vector3::new(0.0, 0.0, 1.0)),
                ray(o, Vector3::new(0.0, 0.2, 1.05)),
                ray(o, Vector3::new(0.0, 0.1, 1.2)),
            ],
        }];
        assert!(search(&cams, &c, &AssociationParams::default())
            .candidates
            .is_empty());
    }

    #[test]
    fn the_work_stays_within_its_bound() {
        let c = Constellation::new(&LEDS).unwrap();
        let o1 = Vector3::new(-4.0, 0.3, 1.2);
        let o2 = Vector3::new(0.2, -4.5, 1.1);
        // Twelve lights of no vehicle, close together near the room's centre.
        let mut cams = vec![
            CameraRays {
                camera: 0,
                rays: Vec::new(),
            },
            CameraRays {
                camera: 1,
                rays: Vec::new(),
            },
        ];
        for k in 0..6 {
            let x = Vector3::new(
                0.07 * k as f64,
                0.05 * (k % 3) as f64,
                1.0 + 0.03 * k as f64,
            );
            cams[0].rays.push(ray(o1, x));
            cams[1].rays.push(ray(o2, x + Vector3::new(0.0, 0.0, 0.01)));
        }
        let params = AssociationParams {
            max_minimal_solves: 300,
            ..AssociationParams::default()
        };
        assert!(search(&cams, &c, &params).solves <= 300);
    }
}
