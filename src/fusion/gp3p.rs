//! The generalised three-point pose: every rigid motion that puts three known body points on
//! three rays that need not share an origin (rays of two or three cameras, or of one).
//!
//! Nistér and Stewénius ("A minimal solution to the generalised 3-point pose problem", J. Math.
//! Imaging Vision 27(1), 2007) reduce the problem to an octic: up to eight solutions. Here the
//! same solutions are found numerically on the depths along the rays, `X_i = o_i + l_i u_i`:
//! * the two distance constraints through the first point, `|X_1 - X_j| = d_1j` (j = 2, 3),
//!   give `l_j` in closed form from `l_1` (a quadratic: two branches, which meet where its
//!   discriminant vanishes); the `l_1` where both exist is an interval, itself in closed form
//!   (where `X_1` is within `d_1j` of ray j's line);
//! * on that interval the third constraint `|X_2 - X_3|^2 - d_23^2` is sampled on a Chebyshev
//!   grid (dense where the branches meet and the depths change fastest) on each of the four
//!   branch pairs, and every sign change is bisected to machine precision;
//! * each root's three room points are registered onto the body points (Horn's closed form,
//!   [`super::pose6::register`]).
//!
//! Two roots closer together than a grid step on one branch pair are missed (they cancel in
//! sign); the grid has [`GRID`] steps, so that only happens at a near-double root, a pose the
//! three rays barely determine, which the caller's verification on the other rays would not
//! trust anyway. Work: [`GRID`] + 1 evaluations of four branch pairs, plus 60 bisection steps
//! per root: 8 to 11 us on this machine (`cargo bench --bench cold_start`).

use nalgebra::{Rotation3, Vector3};

use super::pose6::register;

/// Grid steps over the first depth's interval.
pub const GRID: usize = 48;
/// Bisection steps per root (the interval shrinks 2^60 times: below 1e-12 m for any room).
const BISECTIONS: usize = 60;
/// A near-double root is a solution when the third distance is met within this, metres.
pub const NEAR_ROOT_M: f64 = 0.003;

/// A ray in the room frame: its origin (the camera's centre) and unit direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayLine {
    pub origin: Vector3<f64>,
    pub dir: Vector3<f64>,
}

impl RayLine {
    fn at(&self, depth: f64) -> Vector3<f64> {
        self.origin + self.dir * depth
    }
}

/// The interval of depths `l` along `a` for which the point `a(l)` is within `d` of the line
/// of `b` (both ways along it), clipped to `range`; `None` when empty.
pub fn depth_interval(a: &RayLine, b: &RayLine, d: f64, range: (f64, f64)) -> Option<(f64, f64)> {
    let perp = |v: Vector3<f64>| v - b.dir * b.dir.dot(&v);
    let p = perp(a.origin - b.origin);
    let c = perp(a.dir);
    let cc = c.norm_squared();
    let (lo, hi) = if cc < 1e-18 {
        // Parallel lines: always within or never.
        if p.norm_squared() <= d * d {
            range
        } else {
            return None;
        }
    } else {
        // |p + l c|^2 <= d^2.
        let pc = p.dot(&c);
        let disc = pc * pc - cc * (p.norm_squared() - d * d);
        if disc < 0.0 {
            return None;
        }
        let s = disc.sqrt();
        ((-pc - s) / cc, (-pc + s) / cc)
    };
    let (lo, hi) = (lo.max(range.0), hi.min(range.1));
    (lo <= hi).then_some((lo, hi))
}

/// The depth along `b` at distance `d` from `x` on branch `sign` (+1 far, -1 near); `None`
/// where there is none in front of `b`'s origin.
fn depth_at(x: &Vector3<f64>, b: &RayLine, d: f64, sign: f64) -> Option<f64> {
    let w = x - b.origin;
    let along = b.dir.dot(&w);
    let disc = along * along - w.norm_squared() + d * d;
    // At the interval's ends the discriminant is zero up to rounding.
    let l = along + sign * disc.max(0.0).sqrt();
    (disc > -1e-9 * (1.0 + d * d) && l > 0.0).then_some(l)
}

/// Every pose `(body_to_room, translation)` with `room = R body + t` that puts `body[i]` on
/// `rays[i]` at a depth within `range` (metres).
pub fn solve(
    rays: &[RayLine; 3],
    body: &[Vector3<f64>; 3],
    range: (f64, f64),
) -> Vec<(Rotation3<f64>, Vector3<f64>)> {
    let d12 = (body[0] - body[1]).norm();
    let d13 = (body[0] - body[2]).norm();
    let d23 = (body[1] - body[2]).norm();
    let Some(i2) = depth_interval(&rays[0], &rays[1], d12, range) else {
        return Vec::new();
    };
    let Some(i3) = depth_interval(&rays[0], &rays[2], d13, range) else {
        return Vec::new();
    };
    let (lo, hi) = (i2.0.max(i3.0), i2.1.min(i3.1));
    if lo > hi {
        return Vec::new();
    }
    // The third constraint on a branch pair at first depth l: the points and the residual.
    let points = |l: f64, s2: f64, s3: f64| -> Option<([Vector3<f64>; 3], f64)> {
        let x1 = rays[0].at(l);
        let x2 = rays[1].at(depth_at(&x1, &rays[1], d12, s2)?);
        let x3 = rays[2].at(depth_at(&x1, &rays[2], d13, s3)?);
        let g = (x2 - x3).norm_squared() - d23 * d23;
        Some(([x1, x2, x3], g))
    };
    let (mid, half) = ((lo + hi) / 2.0, (hi - lo) / 2.0);
    let grid: Vec<f64> = (0..=GRID)
        .map(|k| mid - half * (std::f64::consts::PI * k as f64 / GRID as f64).cos())
        .collect();
    // A near-double root (two solutions less than a grid step apart, or a tangent one that
    // noise has lifted off zero) shows as a small extremum of the residual between two grid
    // points of the same sign: it is searched there. Accepted as a solution within
    // NEAR_ROOT_M of the third distance.
    let near_tol = 2.0 * d23 * NEAR_ROOT_M;
    let mut roots: Vec<(f64, f64, f64)> = Vec::new();
    for (s2, s3) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        let g = |x: f64| points(x, s2, s3).map(|p| p.1);
        // Runs of consecutive grid points where the branch pair exists.
        let vals: Vec<Option<f64>> = grid.iter().map(|&l| g(l)).collect();
        let runs = grid
            .iter()
            .zip(&vals)
            .collect::<Vec<_>>()
            .split(|(_, v)| v.is_none())
            .map(|r| {
                r.iter()
                    .filter_map(|(l, v)| v.map(|v| (**l, v)))
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>();
        for run in runs {
            for w in run.windows(2) {
                let ((a, ga), (b, gb)) = (w[0], w[1]);
                if ga == 0.0 || (ga < 0.0) != (gb < 0.0) {
                    if let Some(x) = bisect(g, (a, ga), b) {
                        roots.push((x, s2, s3));
                    }
                }
            }
            for w in run.windows(3) {
                let ((a, ga), (_, gb), (c, gc)) = (w[0], w[1], w[2]);
                let same = (ga < 0.0) == (gb < 0.0) && (gb < 0.0) == (gc < 0.0);
                if !(same && gb.abs() < ga.abs() && gb.abs() < gc.abs()) {
                    continue;
                }
                let sign = gb.signum();
                let Some((x, gx)) = golden_min(|x| g(x).map(|v| v * sign), a, c) else {
                    continue;
                };
                let gx = gx * sign;
                if (gx < 0.0) != (gb < 0.0) {
                    roots.extend(bisect(g, (a, ga), x).map(|r| (r, s2, s3)));
                    roots.extend(bisect(g, (x, gx), c).map(|r| (r, s2, s3)));
                } else if gx.abs() <= near_tol {
                    roots.push((x, s2, s3));
                }
            }
        }
    }
    let mut out: Vec<(Rotation3<f64>, Vector3<f64>)> = Vec::new();
    for (x, s2, s3) in roots {
        let Some((pts, gx)) = points(x, s2, s3) else {
            continue;
        };
        if gx.abs() > near_tol {
            continue;
        }
        if let Some(pose) = register(body, &pts, &[1.0; 3]) {
            // The same solution found from both sides of a near-double root once.
            let dup = out.iter().any(|(r, t)| {
                (r.matrix() - pose.0.matrix()).norm() < 1e-9 && (t - pose.1).norm() < 1e-9
            });
            if !dup {
                out.push(pose);
            }
        }
    }
    out
}

/// The minimum of `f` on `[a, b]` by golden-section search (Kiefer 1953), and its value.
fn golden_min(f: impl Fn(f64) -> Option<f64>, mut a: f64, mut b: f64) -> Option<(f64, f64)> {
    let r = (5f64.sqrt() - 1.0) / 2.0;
    let (mut c, mut d) = (b - r * (b - a), a + r * (b - a));
    let (mut fc, mut fd) = (f(c)?, f(d)?);
    for _ in 0..BISECTIONS {
        if fc < fd {
            b = d;
            (d, fd) = (c, fc);
            c = b - r * (b - a);
            fc = f(c)?;
        } else {
            a = c;
            (c, fc) = (d, fd);
            d = a + r * (b - a);
            fd = f(d)?;
        }
    }
    let x = (a + b) / 2.0;
    Some((x, f(x)?))
}

/// A root of `f` between `a` (where it is `fa`) and `b`, where it has the other sign.
fn bisect(f: impl Fn(f64) -> Option<f64>, (mut a, fa): (f64, f64), mut b: f64) -> Option<f64> {
    let neg = fa < 0.0;
    for _ in 0..BISECTIONS {
        let m = (a + b) / 2.0;
        let fm = f(m)?;
        if fm == 0.0 {
            return Some(m);
        }
        if (fm < 0.0) == neg {
            a = m;
        } else {
            b = m;
        }
    }
    Some((a + b) / 2.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray_to(origin: Vector3<f64>, p: Vector3<f64>) -> RayLine {
        RayLine {
            origin,
            dir: (p - origin).normalize(),
        }
    }

    /// Whether one of the solutions is the true pose.
    fn finds(
        sols: &[(Rotation3<f64>, Vector3<f64>)],
        rot: &Rotation3<f64>,
        t: &Vector3<f64>,
    ) -> bool {
        sols.iter()
            .any(|(r, x)| (r.matrix() - rot.matrix()).norm() < 1e-7 && (x - t).norm() < 1e-7)
    }

    const BODY: [[f64; 3]; 4] = [
        [0.12, 0.0, -0.02],
        [-0.05, 0.10, -0.02],
        [-0.07, -0.08, -0.03],
        [0.03, 0.02, -0.09],
    ];

    #[test]
    fn the_true_pose_is_among_the_solutions_for_one_two_and_three_cameras() {
        let cams = [
            Vector3::new(-3.0, 0.2, 1.0),
            Vector3::new(0.1, -4.0, 1.2),
            Vector3::new(2.5, 2.5, 2.0),
        ];
        let body: [Vector3<f64>; 3] = [
            Vector3::from(BODY[0]),
            Vector3::from(BODY[1]),
            Vector3::from(BODY[3]),
        ];
        // Which camera sees each of the three points.
        let layouts = [
            [0, 0, 0],
            [0, 0, 1],
            [0, 1, 1],
            [1, 0, 0],
            [0, 1, 2],
            [2, 2, 0],
        ];
        let mut n = 0;
        for k in 0..40 {
            let f = k as f64;
            let rot = Rotation3::from_euler_angles(0.3 * f.sin(), 0.2 * f.cos(), 0.7 * f);
            let t = Vector3::new(
                0.8 * (0.5 * f).sin(),
                0.6 * (0.3 * f).cos(),
                1.0 + 0.3 * f.sin(),
            );
            for layout in layouts {
                let rays = [0, 1, 2].map(|i| ray_to(cams[layout[i]], rot * body[i] + t));
                let sols = solve(&rays, &body, (0.1, 20.0));
                assert!(sols.len() <= 8, "{} solutions", sols.len());
                assert!(
                    finds(&sols, &rot, &t),
                    "pose {k} layout {layout:?}: {sols:?}"
                );
                n += 1;
            }
        }
        assert_eq!(n, 240);
    }

    #[test]
    fn a_central_camera_gives_the_p3p_solutions_and_nothing_beyond_its_range() {
        let o = Vector3::new(0.0, -4.0, 1.0);
        let body = [BODY[0], BODY[1], BODY[2]].map(Vector3::from);
        let rot = Rotation3::from_euler_angles(0.1, -0.2, 2.0);
        let t = Vector3::new(0.2, 0.3, 1.1);
        let rays = [0, 1, 2].map(|i| ray_to(o, rot * body[i] + t));
        let sols = solve(&rays, &body, (0.1, 20.0));
        assert!(finds(&sols, &rot, &t));
        // P3P has at most four solutions in front of the camera.
        assert!(sols.len() <= 4, "{}", sols.len());
        // Every solution puts each point on its ray.
        for (r, x) in &sols {
            for i in 0..3 {
                let p = r * body[i] + x;
                let v = p - rays[i].origin;
                assert!(v.cross(&rays[i].dir).norm() < 1e-8 * v.norm());
            }
        }
        // The vehicle is about 4.3 m away: a range that ends at 3 m finds nothing.
        assert!(solve(&rays, &body, (0.1, 3.0)).is_empty());
    }

    #[test]
    fn rays_that_cannot_meet_the_distances_give_nothing() {
        let body = [BODY[0], BODY[1], BODY[2]].map(Vector3::from);
        // Three rays from cameras 8 m apart, pointing away from each other.
        let rays = [
            RayLine {
                origin: Vector3::new(-4.0, 0.0, 1.0),
                dir: Vector3::new(-1.0, 0.0, 0.0),
            },
            RayLine {
                origin: Vector3::new(4.0, 0.0, 1.0),
                dir: Vector3::new(1.0, 0.0, 0.0),
            },
            RayLine {
                origin: Vector3::new(0.0, 4.0, 1.0),
                dir: Vector3::new(0.0, 1.0, 0.0),
            },
        ];
        assert!(solve(&rays, &body, (0.1, 20.0)).is_empty());
    }

    #[test]
    fn the_depth_interval_is_where_a_point_is_within_reach_of_the_other_line() {
        let a = RayLine {
            origin: Vector3::zeros(),
            dir: Vector3::x(),
        };
        let b = RayLine {
            origin: Vector3::new(5.0, -3.0, 0.0),
            dir: Vector3::y(),
        };
        let (lo, hi) = depth_interval(&a, &b, 0.5, (0.1, 20.0)).unwrap();
        assert!((lo - 4.5).abs() < 1e-12 && (hi - 5.5).abs() < 1e-12);
        assert!(depth_interval(&a, &b, 0.5, (0.1, 4.0)).is_none());
        // The same camera, rays 2 degrees apart, points 0.2 m apart: within 5.73 m.
        let c = RayLine {
            origin: Vector3::zeros(),
            dir: Vector3::new(2f64.to_radians().cos(), 2f64.to_radians().sin(), 0.0),
        };
        let (_, hi) = depth_interval(&a, &c, 0.2, (0.1, 20.0)).unwrap();
        assert!((hi - 0.2 / 2f64.to_radians().sin()).abs() < 1e-9, "{hi}");
    }
}
