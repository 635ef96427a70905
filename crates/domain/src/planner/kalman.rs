//! Linear-algebra kernels shared by the expectation methods: the leaders' trace of Λ⁻¹, an
//! SPD inverse, one link's Kalman covariance update, and the trace reduction a link's update
//! would give without forming it.

use nalgebra::{DMatrix, Matrix2, Vector2};

use crate::measurement::LinkJacobian;

/// Trace of the leaders' block of Λ⁻¹, or `None` if Λ is not positive definite.
pub(super) fn leader_cost(lambda: DMatrix<f64>, leader_coords: &[usize]) -> Option<f64> {
    let chol = lambda.cholesky()?;
    let l = chol.l_dirty();
    let d = l.nrows();
    let mut y = vec![0.0; d];
    let mut total = 0.0;
    // (Λ⁻¹)_cc = ‖L⁻¹ e_c‖²: one forward substitution per leader coordinate.
    for &c in leader_coords {
        y.iter_mut().for_each(|v| *v = 0.0);
        for i in c..d {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in c..i {
                s -= l[(i, k)] * y[k];
            }
            y[i] = s / l[(i, i)];
        }
        total += y[c..].iter().map(|v| v * v).sum::<f64>();
    }
    total.is_finite().then_some(total)
}

/// The 2×2 covariance of the link's relative coordinate p_a − p_b (p_a for an anchor link)
/// under covariance `p`.
pub(super) fn relative_block(p: &DMatrix<f64>, j: &LinkJacobian) -> Matrix2<f64> {
    let a = 2 * j.a;
    let block = |r: usize, c: usize| p.fixed_view::<2, 2>(r, c).into_owned();
    let mut out = block(a, a);
    if let Some(b) = j.b {
        let b = 2 * b;
        out += block(b, b) - block(a, b) - block(b, a);
    }
    out
}

/// Λ⁻¹ of a symmetric positive definite Λ, or `None` if it is not: Cholesky Λ = LLᵀ, then
/// X = L⁻¹ and Λ⁻¹ = XᵀX, on row-major lower triangles so every inner loop runs over
/// contiguous slices (a third of the flops of solving against I, no bounds checks inside).
pub(super) fn spd_inverse(a: DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    // Row i of a lower triangle starts at i(i+1)/2 and holds columns 0..=i.
    let start = |i: usize| i * (i + 1) / 2;
    let mut l = vec![0.0; start(n)];
    for i in 0..n {
        for k in 0..=i {
            // Λ is symmetric: its lower triangle, row by row (column-major: (i, k) = (k, i)).
            let row_i = &l[start(i)..start(i) + k];
            let row_k = &l[start(k)..start(k) + k];
            let dot: f64 = row_i.iter().zip(row_k).map(|(x, y)| x * y).sum();
            let value = a[(i, k)] - dot;
            if i == k {
                if !(value > 0.0 && value.is_finite()) {
                    return None;
                }
                l[start(i) + i] = value.sqrt();
            } else {
                l[start(i) + k] = value / l[start(k) + k];
            }
        }
    }
    // X = L⁻¹, row by row: X_i = (e_i − Σ_{m<i} L_im X_m) / L_ii (rows are lower-triangular).
    let mut x = vec![0.0; start(n)];
    for i in 0..n {
        let (done, rest) = x.split_at_mut(start(i));
        let row = &mut rest[..=i];
        for m in 0..i {
            let factor = l[start(i) + m];
            for (value, xm) in row[..=m].iter_mut().zip(&done[start(m)..start(m) + m + 1]) {
                *value -= factor * xm;
            }
        }
        row[i] += 1.0;
        let inv = 1.0 / l[start(i) + i];
        row.iter_mut().for_each(|v| *v *= inv);
    }
    // Λ⁻¹ = XᵀX = Σ_m X_mᵀ X_m: rank-one updates of the lower triangle by each row of X.
    let mut p = vec![0.0; start(n)];
    for m in 0..n {
        let xm = &x[start(m)..start(m) + m + 1];
        for i in 0..=m {
            let factor = xm[i];
            for (value, xk) in p[start(i)..start(i) + i + 1].iter_mut().zip(&xm[..=i]) {
                *value += factor * xk;
            }
        }
    }
    let out = DMatrix::from_fn(n, n, |i, k| {
        let (i, k) = if i >= k { (i, k) } else { (k, i) };
        p[start(i) + k]
    });
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// One link's covariance update E ← E − w·E Hᵀ(H E Hᵀ + R)⁻¹ H E (w = 1: a Kalman update,
/// w = p: the sequential bound's expected update), with reused row buffers: HE and
/// w·S⁻¹HE, one vector per measurement row (vectorisable loops).
pub(super) struct CovarianceUpdate {
    d: usize,
    h0: Vec<f64>,
    h1: Vec<f64>,
    g0: Vec<f64>,
    g1: Vec<f64>,
}

/// Largest state dimension (2 × robots) whose update runs with its size known at compile
/// time: small teams (the paper's three robots, d = 6) are the service's common case, and
/// with d a constant the d-long loops unroll into a few vector operations instead of
/// running as short loops with remainders (the update was the largest part of a paper-team
/// plan's state table).
const FIXED_MAX_DIM: usize = 8;

impl CovarianceUpdate {
    pub(super) fn new(d: usize) -> Self {
        // The fixed-size path keeps its rows on the stack.
        let buffer = if d <= FIXED_MAX_DIM { 0 } else { d };
        Self {
            d,
            h0: vec![0.0; buffer],
            h1: vec![0.0; buffer],
            g0: vec![0.0; buffer],
            g1: vec![0.0; buffer],
        }
    }

    /// `None` if H E Hᵀ + R is not positive definite.
    pub(super) fn apply(
        &mut self,
        e: &mut DMatrix<f64>,
        j: &LinkJacobian,
        weight: f64,
    ) -> Option<()> {
        let m = innovation_inverse(e, j)? * weight;
        let data = e.as_mut_slice();
        debug_assert_eq!(data.len(), self.d * self.d);
        match self.d {
            2 => update_fixed::<2>(data, j, &m),
            4 => update_fixed::<4>(data, j, &m),
            6 => update_fixed::<6>(data, j, &m),
            8 => update_fixed::<8>(data, j, &m),
            d => {
                let (h0, h1, g0, g1) = (
                    &mut self.h0[..d],
                    &mut self.h1[..d],
                    &mut self.g0[..d],
                    &mut self.g1[..d],
                );
                update_rows(data, d, j, &m, h0, h1, g0, g1);
            }
        }
        Some(())
    }
}

/// [`update_rows`] with d = `D` a constant and the rows on the stack.
fn update_fixed<const D: usize>(data: &mut [f64], j: &LinkJacobian, m: &Matrix2<f64>) {
    let (mut h0, mut h1, mut g0, mut g1) = ([0.0; D], [0.0; D], [0.0; D], [0.0; D]);
    update_rows(data, D, j, m, &mut h0, &mut h1, &mut g0, &mut g1);
}

/// E ← E − (HE)ᵀ M (HE) for E (d × d, column-major `data`, symmetric) and M = w·S⁻¹; the rows
/// of HE go to `h0`, `h1` and those of M·HE to `g0`, `g1` (each d long). Inlined into each
/// [`update_fixed`] so that d is a constant there; the arithmetic is the same either way.
#[inline(always)]
#[allow(clippy::too_many_arguments)] // four scratch rows, reused rather than allocated
fn update_rows(
    data: &mut [f64],
    d: usize,
    j: &LinkJacobian,
    m: &Matrix2<f64>,
    h0: &mut [f64],
    h1: &mut [f64],
    g0: &mut [f64],
    g1: &mut [f64],
) {
    if j.rows == 1 {
        return update_one_row(data, d, j, m[(0, 0)], h0, g0);
    }
    // Ē is symmetric: row a of Ē is column a, contiguous in memory.
    let column = |c: usize| &data[c * d..(c + 1) * d];
    let (ax, ay) = (column(2 * j.a), column(2 * j.a + 1));
    let (c00, c01, c10, c11) = (
        j.coeff[(0, 0)],
        j.coeff[(0, 1)],
        j.coeff[(1, 0)],
        j.coeff[(1, 1)],
    );
    // Zipped slices throughout: no index, no bounds check in the d-long loops.
    let rows = h0.iter_mut().zip(h1.iter_mut()).zip(ax.iter().zip(ay));
    match j.b {
        Some(b) => {
            let (bx, by) = (column(2 * b), column(2 * b + 1));
            for (((h0k, h1k), (ak, ayk)), (bk, byk)) in rows.zip(bx.iter().zip(by)) {
                let (rx, ry) = (ak - bk, ayk - byk);
                *h0k = c00 * rx + c01 * ry;
                *h1k = c10 * rx + c11 * ry;
            }
        }
        None => {
            for ((h0k, h1k), (ak, ayk)) in rows {
                *h0k = c00 * ak + c01 * ayk;
                *h1k = c10 * ak + c11 * ayk;
            }
        }
    }
    let (m00, m01, m10, m11) = (m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]);
    for (((g0k, g1k), a), b) in g0
        .iter_mut()
        .zip(g1.iter_mut())
        .zip(h0.iter())
        .zip(h1.iter())
    {
        *g0k = m00 * a + m01 * b;
        *g1k = m10 * a + m11 * b;
    }
    for ((column, x), y) in data.chunks_exact_mut(d).zip(g0.iter()).zip(g1.iter()) {
        for ((value, a), b) in column.iter_mut().zip(h0.iter()).zip(h1.iter()) {
            *value -= a * x + b * y;
        }
    }
}

/// [`update_rows`] for a one-row H (a range link): E ← E − m·(hE)ᵀ(hE), half the work of
/// the two-row form, whose second row is zero here (measured: the sequential bound's
/// updates were 69 % of a 48-node range-model plan). The same sums in the same order as
/// the two-row form with its zero row dropped, so the results are identical.
#[inline(always)]
fn update_one_row(
    data: &mut [f64],
    d: usize,
    j: &LinkJacobian,
    m: f64,
    h: &mut [f64],
    g: &mut [f64],
) {
    let column = |c: usize| &data[c * d..(c + 1) * d];
    let (ax, ay) = (column(2 * j.a), column(2 * j.a + 1));
    let (c0, c1) = (j.coeff[(0, 0)], j.coeff[(0, 1)]);
    match j.b {
        Some(b) => {
            let (bx, by) = (column(2 * b), column(2 * b + 1));
            for ((hk, (ak, ayk)), (bk, byk)) in
                h.iter_mut().zip(ax.iter().zip(ay)).zip(bx.iter().zip(by))
            {
                *hk = c0 * (ak - bk) + c1 * (ayk - byk);
            }
        }
        None => {
            for (hk, (ak, ayk)) in h.iter_mut().zip(ax.iter().zip(ay)) {
                *hk = c0 * ak + c1 * ayk;
            }
        }
    }
    for (gk, hk) in g.iter_mut().zip(h.iter()) {
        *gk = m * hk;
    }
    for (column, x) in data.chunks_exact_mut(d).zip(g.iter()) {
        for (value, a) in column.iter_mut().zip(h.iter()) {
            *value -= a * x;
        }
    }
}

/// tr_L(E) minus the leaders' trace after a Kalman update of E with link `j`: the
/// reduction Σ_{c ∈ L} (HE)_cᵀ S⁻¹ (HE)_c, without forming the updated matrix (a state
/// whose cost is all that is needed). `None` if S is not positive definite.
pub(super) fn leader_reduction(
    e: &DMatrix<f64>,
    j: &LinkJacobian,
    leader_coords: &[usize],
) -> Option<f64> {
    let s_inv = innovation_inverse(e, j)?;
    let a = 2 * j.a;
    let mut total = 0.0;
    for &c in leader_coords {
        // E is symmetric: column c of HE is H applied to column c of E.
        let mut r = Vector2::new(e[(a, c)], e[(a + 1, c)]);
        if let Some(b) = j.b {
            r -= Vector2::new(e[(2 * b, c)], e[(2 * b + 1, c)]);
        }
        let h = j.coeff * r;
        total += h.dot(&(s_inv * h));
    }
    total.is_finite().then_some(total)
}

/// S⁻¹ for the innovation covariance S = H E Hᵀ + R of link `j` (its first row only for a
/// one-row link), or `None` if S is not positive definite.
fn innovation_inverse(e: &DMatrix<f64>, j: &LinkJacobian) -> Option<Matrix2<f64>> {
    let s = j.coeff * relative_block(e, j) * j.coeff.transpose() + j.noise;
    if j.rows == 1 {
        let s00 = s[(0, 0)];
        if !(s00 > 0.0 && s00.is_finite()) {
            return None;
        }
        Some(Matrix2::new(1.0 / s00, 0.0, 0.0, 0.0))
    } else {
        symmetric_inverse_2x2(&s)
    }
}

/// The inverse of a symmetric 2×2 matrix (its lower triangle, as a Cholesky factorisation
/// reads it), or `None` unless it is positive definite and finite. In closed form: one
/// division instead of the factorisation's two square roots and its triangular inverse,
/// which made this the planner's most expensive function (12 % of a paper-team plan's
/// sampled time, `perf`), though it is only a handful of instructions.
fn symmetric_inverse_2x2(s: &Matrix2<f64>) -> Option<Matrix2<f64>> {
    let (a, b, c) = (s[(0, 0)], s[(1, 0)], s[(1, 1)]);
    let det = a * c - b * b;
    if !(a > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    let inv = 1.0 / det;
    Some(Matrix2::new(c * inv, -b * inv, -b * inv, a * inv))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The in-place inverse against nalgebra's LU inverse on SPD matrices of several sizes
    /// and conditions; a matrix that is not positive definite is refused.
    #[test]
    fn spd_inverse_matches_a_general_inverse_and_refuses_indefinite_matrices() {
        for (n, scale) in [(1, 1.0), (2, 1e-3), (6, 1.0), (13, 1e3), (24, 1.0)] {
            let a = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 5) as f64 - 2.0 + 0.1);
            let spd = (&a * a.transpose() + DMatrix::identity(n, n)) * scale;
            let ours = spd_inverse(spd.clone()).expect("SPD");
            let reference = spd.try_inverse().expect("invertible");
            let error = (&ours - &reference).abs().max() / reference.abs().max();
            assert!(error <= 1e-12, "n = {n}: relative error {error}");
            assert_eq!(ours, ours.transpose(), "symmetric by construction");
        }
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(spd_inverse(indefinite).is_none());
        let nan = DMatrix::from_row_slice(1, 1, &[f64::NAN]);
        assert!(spd_inverse(nan).is_none());
    }

    /// The fixed-size update gives the dynamic one's result bit for bit, and both match the
    /// Kalman update E − E Hᵀ (H E Hᵀ + R)⁻¹ H E formed with nalgebra, for a two-row
    /// robot–robot link, a one-row link and a robot–anchor link on a 6 × 6 covariance.
    #[test]
    fn fixed_size_update_matches_the_dynamic_one_and_the_kalman_formula() {
        let d = 6;
        let a = DMatrix::from_fn(d, d, |i, j| ((i * 5 + j * 3) % 7) as f64 * 0.05 - 0.1);
        let e = &a * a.transpose() + DMatrix::identity(d, d) * 0.2;
        let links = [
            LinkJacobian {
                a: 0,
                b: Some(2),
                rows: 2,
                coeff: Matrix2::new(1.0, 0.2, -0.3, 0.9),
                noise: Matrix2::new(0.05, 0.01, 0.01, 0.04),
            },
            LinkJacobian {
                a: 1,
                b: Some(2),
                rows: 1,
                coeff: Matrix2::new(0.6, 0.8, 0.0, 0.0),
                noise: Matrix2::new(0.02, 0.0, 0.0, 0.0),
            },
            LinkJacobian {
                a: 1,
                b: None,
                rows: 2,
                coeff: Matrix2::identity(),
                noise: Matrix2::identity() * 0.03,
            },
        ];
        for j in &links {
            let m = innovation_inverse(&e, j).expect("positive definite");
            let mut fixed = e.clone();
            update_fixed::<6>(fixed.as_mut_slice(), j, &m);
            let mut dynamic = e.clone();
            let mut rows = vec![vec![0.0; d]; 4];
            let [h0, h1, g0, g1] = &mut rows[..] else {
                unreachable!()
            };
            update_rows(dynamic.as_mut_slice(), d, j, &m, h0, h1, g0, g1);
            assert_eq!(fixed, dynamic, "link {}-{:?}", j.a, j.b);

            let mut h = DMatrix::zeros(j.rows, d);
            for r in 0..j.rows {
                for c in 0..2 {
                    h[(r, 2 * j.a + c)] = j.coeff[(r, c)];
                    if let Some(b) = j.b {
                        h[(r, 2 * b + c)] = -j.coeff[(r, c)];
                    }
                }
            }
            let noise = j.noise.view((0, 0), (j.rows, j.rows)).into_owned();
            let s = &h * &e * h.transpose() + noise;
            let s_inv = s.try_inverse().expect("invertible");
            let kalman = &e - &e * h.transpose() * s_inv * &h * &e;
            let error = (&fixed - &kalman).abs().max();
            assert!(error <= 1e-14, "link {}-{:?}: {error}", j.a, j.b);
        }
    }

    /// The closed-form 2×2 inverse against nalgebra's Cholesky inverse, from well to badly
    /// conditioned; singular, indefinite, infinite and NaN matrices are refused.
    #[test]
    fn closed_form_2x2_inverse_matches_cholesky_and_refuses_what_it_cannot_invert() {
        for (a, b, c) in [
            (1.0, 0.0, 1.0),
            (0.28, 0.05, 0.31),
            (2.0, -1.9, 2.0),
            (1e-6, 3e-7, 4e-6),
            (1e6, 0.0, 1e-6),
            (1.0, 0.999_999, 1.0),
        ] {
            let s = Matrix2::new(a, b, b, c);
            let ours = symmetric_inverse_2x2(&s).expect("SPD");
            let reference = s.cholesky().expect("SPD").inverse();
            let error = (ours - reference).abs().max() / reference.abs().max();
            // The condition number times machine epsilon bounds both.
            let condition = s.symmetric_eigenvalues().max() / s.symmetric_eigenvalues().min();
            assert!(error <= 1e-15 * condition.max(1.0) * 4.0, "{s}: {error}");
            assert_eq!(ours, ours.transpose(), "symmetric by construction");
        }
        for (a, b, c) in [
            (1.0, 1.0, 1.0),
            (1.0, 2.0, 1.0),
            (-1.0, 0.0, -1.0),
            (0.0, 0.0, 1.0),
            (f64::INFINITY, 0.0, 1.0),
            (f64::NAN, 0.0, 1.0),
            (1.0, 0.0, f64::NAN),
        ] {
            assert!(
                symmetric_inverse_2x2(&Matrix2::new(a, b, b, c)).is_none(),
                "{a} {b} {c}"
            );
        }
    }
}
