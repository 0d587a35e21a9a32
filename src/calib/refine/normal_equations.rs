//! The flight refinement's normal equations, built per linearisation and reduced to the cameras
//! by the Schur complement of the 3x3 point blocks (Triggs et al., "Bundle Adjustment: A Modern
//! Synthesis", 2000, section 6.1), then solved with Levenberg-Marquardt damping.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6x3, SMatrix, Vector2, Vector3};

use super::{huber_weight, jacobians, residual, PoseState, Problem};

/// The normal equations of one linearisation.
pub(super) struct NormalEquations {
    dim: usize,
    /// Camera blocks (with their couplings through anchors: none) and gradient.
    u: DMatrix<f64>,
    ea: DVector<f64>,
    points: Vec<PointBlock>,
}

/// One point's part of the normal equations: V, its gradient, and the couplings W to the
/// cameras that see it.
type PointBlock = (Matrix3<f64>, Vector3<f64>, Vec<(usize, Matrix6x3<f64>)>);

/// The reduced camera system, its right-hand side, and the inverted point blocks.
type Reduced = (DMatrix<f64>, DVector<f64>, Vec<Matrix3<f64>>);

impl Problem {
    pub(super) fn normal_equations(
        &self,
        poses: &[PoseState],
        xs: &[Vector3<f64>],
        dim: usize,
    ) -> NormalEquations {
        let mut u = DMatrix::<f64>::zeros(dim, dim);
        let mut ea = DVector::<f64>::zeros(dim);
        let mut add_cam = |j: usize, w: f64, a: &SMatrix<f64, 2, 6>, r: &Vector2<f64>| {
            let o = 6 * j;
            let mut blk = u.view_mut((o, o), (6, 6));
            blk += w * a.transpose() * a;
            let mut g = ea.rows_mut(o, 6);
            g += w * a.transpose() * r;
        };
        for (m, p) in &self.anchors {
            let r = residual(m, &poses[m.camera], p);
            let (a, _) = jacobians(m, &poses[m.camera], p);
            add_cam(m.camera, huber_weight(&r, self.huber), &a, &r);
        }
        let mut points = Vec::with_capacity(xs.len());
        for (ms, x) in self.points.iter().zip(xs) {
            let mut v = Matrix3::zeros();
            let mut eb = Vector3::zeros();
            let mut ws = Vec::with_capacity(ms.len());
            for m in ms {
                let pose = &poses[m.camera];
                let r = residual(m, pose, x);
                let (a, b) = jacobians(m, pose, x);
                let w = huber_weight(&r, self.huber);
                add_cam(m.camera, w, &a, &r);
                v += w * b.transpose() * b;
                eb += w * b.transpose() * r;
                ws.push((m.camera, w * a.transpose() * b));
            }
            points.push((v, eb, ws));
        }
        NormalEquations { dim, u, ea, points }
    }
}

impl NormalEquations {
    /// The system reduced to the cameras (Schur complement of the point blocks), damped by
    /// `lambda` (Marquardt: on the diagonal, relative), with the inverted point blocks.
    pub(super) fn reduced(&self, lambda: f64) -> Option<Reduced> {
        let mut s = self.u.clone();
        for k in 0..self.dim {
            s[(k, k)] += lambda * self.u[(k, k)].max(1e-12);
        }
        let mut rhs = self.ea.clone();
        let mut vinv = Vec::with_capacity(self.points.len());
        for (v, eb, ws) in &self.points {
            let mut vd = *v;
            for k in 0..3 {
                vd[(k, k)] += lambda * v[(k, k)].max(1e-12);
            }
            let vi = vd.try_inverse()?;
            for (j, wj) in ws {
                let t = wj * vi;
                let mut g = rhs.rows_mut(6 * j, 6);
                g -= t * eb;
                for (k, wk) in ws {
                    let mut blk = s.view_mut((6 * j, 6 * k), (6, 6));
                    blk -= t * wk.transpose();
                }
            }
            vinv.push(vi);
        }
        Some((s, rhs, vinv))
    }

    /// The damped step: camera corrections (6 per camera) and point moves.
    pub(super) fn solve(&self, lambda: f64) -> Option<(Vec<f64>, Vec<Vector3<f64>>)> {
        let (s, rhs, vinv) = self.reduced(lambda)?;
        let da = -s.cholesky()?.solve(&rhs);
        let dx = self
            .points
            .iter()
            .zip(&vinv)
            .map(|((_, eb, ws), vi)| {
                let mut g = *eb;
                for (j, wj) in ws {
                    g += wj.transpose() * da.rows(6 * j, 6);
                }
                -(vi * g)
            })
            .collect();
        Some((da.as_slice().to_vec(), dx))
    }
}
