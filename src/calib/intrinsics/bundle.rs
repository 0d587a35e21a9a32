//! The bundle of the intrinsics calibration: Levenberg-Marquardt over the lens parameters and
//! every board pose, on the pixel reprojection error with a Huber loss (iteratively reweighted),
//! after Zhang, "A flexible new technique for camera calibration", TPAMI 2000.

use nalgebra::{DMatrix, DVector};

use super::{view_residuals, IntrinsicsError, ModelKind, View, HUBER_PX, MAX_ITER};

pub(super) struct Problem<'a> {
    pub(super) kind: ModelKind,
    pub(super) views: &'a [&'a View],
    pub(super) nk: usize,
    pub(super) offsets: Vec<usize>,
    pub(super) n_res: usize,
}

impl Problem<'_> {
    /// All residuals; `None` if the intrinsics do not make a valid lens. The lens is built
    /// once per call (building a Kannala-Brandt lens scans for its monotonic limit).
    pub(super) fn residuals(&self, x: &[f64]) -> Option<DVector<f64>> {
        let lens = self.kind.lens(&x[..self.nk])?;
        let mut r = DVector::zeros(self.n_res);
        for (vi, v) in self.views.iter().enumerate() {
            let p = &x[self.nk + 6 * vi..self.nk + 6 * vi + 6];
            let o = self.offsets[vi];
            view_residuals(
                &lens,
                p,
                v,
                &mut r.as_mut_slice()[o..o + 2 * v.pixels.len()],
            );
        }
        Some(r)
    }

    /// Numerical Jacobian, exploiting that a view's pose only moves its own residuals.
    pub(super) fn jacobian(&self, x: &[f64]) -> Option<DMatrix<f64>> {
        let np = x.len();
        let mut j = DMatrix::zeros(self.n_res, np);
        let mut xp = x.to_vec();
        for c in 0..self.nk {
            let h = 1e-6 * x[c].abs().max(1e-2);
            xp[c] = x[c] + h;
            let a = self.residuals(&xp)?;
            xp[c] = x[c] - h;
            let b = self.residuals(&xp)?;
            xp[c] = x[c];
            j.set_column(c, &((a - b) / (2.0 * h)));
        }
        let lens = self.kind.lens(&x[..self.nk])?;
        for (vi, v) in self.views.iter().enumerate() {
            let o = self.offsets[vi];
            let m = 2 * v.pixels.len();
            let mut ra = vec![0.0; m];
            let mut rb = vec![0.0; m];
            for q in 0..6 {
                let c = self.nk + 6 * vi + q;
                let h = 1e-7 * x[c].abs().max(1e-1);
                let mut p = x[self.nk + 6 * vi..self.nk + 6 * vi + 6].to_vec();
                p[q] = x[c] + h;
                view_residuals(&lens, &p, v, &mut ra);
                p[q] = x[c] - h;
                view_residuals(&lens, &p, v, &mut rb);
                for i in 0..m {
                    j[(o + i, c)] = (ra[i] - rb[i]) / (2.0 * h);
                }
            }
        }
        Some(j)
    }
}

/// Huber weights (square roots) for residual pairs.
fn huber_weights(r: &DVector<f64>) -> DVector<f64> {
    let mut w = DVector::from_element(r.len(), 1.0);
    for i in (0..r.len()).step_by(2) {
        let e = r[i].hypot(r[i + 1]);
        let s = if e > HUBER_PX {
            (HUBER_PX / e).sqrt()
        } else {
            1.0
        };
        w[i] = s;
        w[i + 1] = s;
    }
    w
}

/// Levenberg-Marquardt on the robustly weighted problem; returns the solution and the final
/// weighted normal matrix.
pub(super) fn bundle(
    prob: &Problem,
    mut x: Vec<f64>,
) -> Result<(Vec<f64>, DMatrix<f64>), IntrinsicsError> {
    let mut lambda = 1e-3;
    let mut r = prob.residuals(&x).ok_or(IntrinsicsError::Diverged)?;
    let mut w = huber_weights(&r);
    let mut cost = r.component_mul(&w).norm_squared();
    let mut jtj = DMatrix::zeros(x.len(), x.len());
    for _ in 0..MAX_ITER {
        let j = prob.jacobian(&x).ok_or(IntrinsicsError::Diverged)?;
        let mut jw = j.clone();
        for (i, mut row) in jw.row_iter_mut().enumerate() {
            row *= w[i];
        }
        let rw = r.component_mul(&w);
        jtj = jw.transpose() * &jw;
        let g = jw.transpose() * &rw;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for d in 0..a.nrows() {
                a[(d, d)] += lambda * (1.0 + jtj[(d, d)]);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let xn: Vec<f64> = x.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
            if let Some(rn) = prob.residuals(&xn) {
                let cn = rn.component_mul(&w).norm_squared();
                if cn < cost {
                    let rel = (cost - cn) / cost.max(1e-30);
                    x = xn;
                    r = rn;
                    w = huber_weights(&r);
                    cost = r.component_mul(&w).norm_squared();
                    lambda = (lambda * 0.3).max(1e-9);
                    improved = true;
                    if rel < 1e-12 || step.norm() < 1e-12 {
                        return Ok((x, jtj));
                    }
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Ok((x, jtj))
}
