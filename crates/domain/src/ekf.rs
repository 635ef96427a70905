//! EKF predict and update for the team belief, and the planner's virtual update.
//!
//! - [`predict`]: motion model eq. (21), P⁺ = P + blockdiag(Qᵢ).
//! - [`update`]: a simulator's real update with measured values, in Joseph form with the
//!   innovation covariance factored by Cholesky; results are symmetrised.
//! - [`virtual_update`] / [`posterior_from_information`]: covariance only, for planning
//!   (eq. 19): information form Y = P⁻¹ + Σ Hᵀ R⁻¹ H, inverted through Cholesky.

use nalgebra::{DMatrix, DVector, Vector2};

use crate::belief::TeamBelief;
use crate::measurement::{LinkJacobian, MeasurementModel};

/// Why an EKF step could not be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EkfError {
    /// `predict` got a number of controls other than one per robot.
    #[error("expected {expected} controls, got {got}")]
    ControlCount {
        /// Number of robots.
        expected: usize,
        /// Number of controls given.
        got: usize,
    },
    /// A measured link names a node past the last anchor.
    #[error("measurement of link {a}–{b}: node index out of range")]
    BadNode {
        /// First node of the link.
        a: usize,
        /// Second node of the link.
        b: usize,
    },
    /// A measured link starts at an anchor (`a ≥ n`) or joins a node to itself.
    #[error("measurement of link {a}–{b}: a must be a robot and a ≠ b")]
    BadLink {
        /// First node of the link.
        a: usize,
        /// Second node of the link.
        b: usize,
    },
    /// A matrix to be factored by Cholesky (innovation covariance S, information matrix) is
    /// not positive definite.
    #[error("covariance not positive definite")]
    NotPositiveDefinite,
    /// A measured value or a result is NaN or infinite.
    #[error("non-finite value")]
    NotFinite,
}

/// One actual measurement of the link a–b: robots `0..n`, anchors `n..n+o`; `a` is a robot.
/// `value` holds eq. (22)'s 2-vector, or eq. (23)'s range in `value.x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// The measuring robot, `0..n`.
    pub a: usize,
    /// The other node: a robot `0..n` or an anchor `n..n+o`, `b ≠ a`.
    pub b: usize,
    /// The measured z: p_a − p_b (eq. 22, m), or the range in `x` (eq. 23, m; `y` unused).
    pub value: Vector2<f64>,
}

/// Motion update (eq. 21): p⁺ = p + u, P⁺ = P + blockdiag(Qᵢ). `controls[i]` for robot `i`.
pub fn predict(belief: &mut TeamBelief, controls: &[Vector2<f64>]) -> Result<(), EkfError> {
    let n = belief.robot_count();
    if controls.len() != n {
        return Err(EkfError::ControlCount {
            expected: n,
            got: controls.len(),
        });
    }
    for (i, u) in controls.iter().enumerate() {
        belief.mean[2 * i] += u.x;
        belief.mean[2 * i + 1] += u.y;
    }
    belief.covariance = predicted_covariance(belief);
    Ok(())
}

/// P + blockdiag(Qᵢ): motion noise is independent across robots, so cross-covariances stay.
pub fn predicted_covariance(belief: &TeamBelief) -> DMatrix<f64> {
    let mut p = belief.covariance.clone();
    for (i, robot) in belief.robots.iter().enumerate() {
        let mut view = p.fixed_view_mut::<2, 2>(2 * i, 2 * i);
        view += robot.motion_noise;
    }
    symmetrize(&mut p);
    p
}

/// The Jacobian of link a–b linearised at the belief's means (`b ≥ n` is an anchor).
pub fn link_jacobian(
    belief: &TeamBelief,
    model: &MeasurementModel,
    a: usize,
    b: usize,
) -> Result<LinkJacobian, EkfError> {
    let n = belief.robot_count();
    let nodes = n + belief.anchors.len();
    if a >= nodes || b >= nodes {
        return Err(EkfError::BadNode { a, b });
    }
    if a >= n || a == b {
        return Err(EkfError::BadLink { a, b });
    }
    let (b_robot, mean_b) = belief.node(b);
    Ok(model.jacobian(a, b_robot, belief.position(a), mean_b))
}

/// Measurement update with actual values for the present links, in one batch: H and h(x)
/// linearised at the prior mean, K = P Hᵀ S⁻¹ with S = H P Hᵀ + R by Cholesky, Joseph form
/// P' = (I − KH) P (I − KH)ᵀ + K R Kᵀ, symmetrised. Degenerate range links (coinciding
/// means) carry no information and are skipped.
pub fn update(
    belief: &mut TeamBelief,
    model: &MeasurementModel,
    measurements: &[Measurement],
) -> Result<(), EkfError> {
    let dim = belief.mean.len();
    let mut jacobians = Vec::with_capacity(measurements.len());
    let mut innovations = Vec::new();
    for m in measurements {
        if !(m.value.x.is_finite() && m.value.y.is_finite()) {
            return Err(EkfError::NotFinite);
        }
        let jac = link_jacobian(belief, model, m.a, m.b)?;
        if jac.rows == 0 {
            continue;
        }
        let (_, mean_b) = belief.node(m.b);
        let predicted = model.predict(belief.position(m.a), mean_b);
        for r in 0..jac.rows {
            innovations.push(m.value[r] - predicted[r]);
        }
        jacobians.push(jac);
    }
    if jacobians.is_empty() {
        return Ok(());
    }
    let rows: usize = jacobians.iter().map(|j| j.rows).sum();
    let mut h = DMatrix::zeros(rows, dim);
    let mut r = DMatrix::zeros(rows, rows);
    let mut at = 0;
    for jac in &jacobians {
        h.rows_mut(at, jac.rows).copy_from(&jac.dense(dim));
        r.view_mut((at, at), (jac.rows, jac.rows))
            .copy_from(&jac.noise_block());
        at += jac.rows;
    }
    let p = &belief.covariance;
    let pht = p * h.transpose();
    let mut s = &h * &pht + &r;
    symmetrize(&mut s);
    let chol = s.cholesky().ok_or(EkfError::NotPositiveDefinite)?;
    // K = P Hᵀ S⁻¹  ⇔  S Kᵀ = H P.
    let k = chol.solve(&pht.transpose()).transpose();
    let innovation = DVector::from_vec(innovations);
    let mean = &belief.mean + &k * innovation;
    let i_kh = DMatrix::identity(dim, dim) - &k * &h;
    let mut cov = &i_kh * p * i_kh.transpose() + &k * r * k.transpose();
    symmetrize(&mut cov);
    if mean.iter().chain(cov.iter()).any(|v| !v.is_finite()) {
        return Err(EkfError::NotFinite);
    }
    belief.mean = mean;
    belief.covariance = cov;
    Ok(())
}

/// Virtual update for planning: the posterior covariance given that `links` are present
/// (no measured values needed). Information form when the prior is positive definite and
/// invertible ([`information_matrix`]) and the update factors, otherwise sequential
/// covariance-form updates (which tolerate a singular prior).
pub fn virtual_update(
    prior: &DMatrix<f64>,
    links: &[LinkJacobian],
) -> Result<DMatrix<f64>, EkfError> {
    if let Some(info) = information_matrix(prior)
        && let Ok(posterior) = posterior_from_information(info, links)
    {
        return Ok(posterior);
    }
    covariance_form_update(prior, links)
}

/// Smallest Cholesky pivot, relative to the largest diagonal entry, at which a covariance's
/// inverse is trusted: below it P is singular up to rounding (e.g. a rank-1 joint covariance,
/// whose pivots of ~1e-18 passed the factorisation and gave an "inverse" of ~1e17 that no
/// information-form update could factor again). Well-conditioned beliefs are far above it.
const INVERSION_PIVOT: f64 = 1e-10;

/// P⁻¹ by Cholesky, or `None` when P is not positive definite or so ill-conditioned (a pivot
/// Lᵢᵢ² below [`INVERSION_PIVOT`] × max Pᵢᵢ) that its inverse is rounding: callers then
/// use the covariance form, which needs no inverse of P.
pub fn information_matrix(p: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let scale = (0..p.nrows()).map(|i| p[(i, i)]).fold(0.0, f64::max);
    let chol = p.clone().cholesky()?;
    let l = chol.l_dirty();
    // NaN pivots fail the test too.
    let trusted = |pivot: f64| pivot * pivot >= INVERSION_PIVOT * scale;
    if !(0..p.nrows()).all(|i| trusted(l[(i, i)])) {
        return None;
    }
    let mut info = chol.inverse();
    symmetrize(&mut info);
    info.iter().all(|v| v.is_finite()).then_some(info)
}

/// The posterior covariance by one sequential Kalman update per link, S = H P Hᵀ + R ⪰ R:
/// defined for every positive semi-definite P, singular included.
pub fn covariance_form_update(
    prior: &DMatrix<f64>,
    links: &[LinkJacobian],
) -> Result<DMatrix<f64>, EkfError> {
    let mut p = prior.clone();
    for jac in links.iter().filter(|j| j.rows > 0) {
        let hp = jac.times(&p);
        let mut hph = jac.times(&hp.transpose());
        symmetrize(&mut hph);
        // H P Hᵀ is a covariance (≥ 0): its computed negative part is rounding, large against
        // a near-noiseless sensor once earlier links made P singular along this one (r =
        // 1e-300 gave S < 0). Clamped, S ⪰ R ≻ 0 factors whatever P's conditioning.
        let s = nonnegative_part(hph) + jac.noise_block();
        let chol = s.cholesky().ok_or(EkfError::NotPositiveDefinite)?;
        let x = chol.solve(&hp);
        p -= hp.transpose() * x;
        symmetrize(&mut p);
    }
    Ok(p)
}

/// The symmetric 1×1 or 2×2 `m` with its negative eigenvalues set to zero (`m` itself when
/// it has none).
fn nonnegative_part(m: DMatrix<f64>) -> DMatrix<f64> {
    if m.nrows() == 1 {
        return m.map(|v| v.max(0.0));
    }
    let (a, b, d) = (m[(0, 0)], m[(0, 1)], m[(1, 1)]);
    if a >= 0.0 && d >= 0.0 && a * d - b * b >= 0.0 {
        return m;
    }
    let eig = nalgebra::SymmetricEigen::new(m);
    let clamped = eig.eigenvalues.map(|l| l.max(0.0));
    &eig.eigenvectors * DMatrix::from_diagonal(&clamped) * eig.eigenvectors.transpose()
}

/// (Y + Σ Hᵀ R⁻¹ H)⁻¹ by Cholesky, for a prior information matrix `info`.
pub fn posterior_from_information(
    mut info: DMatrix<f64>,
    links: &[LinkJacobian],
) -> Result<DMatrix<f64>, EkfError> {
    for jac in links {
        if !jac.add_information(&mut info, 1.0) {
            return Err(EkfError::NotPositiveDefinite);
        }
    }
    let chol = info.cholesky().ok_or(EkfError::NotPositiveDefinite)?;
    let mut p = chol.inverse();
    symmetrize(&mut p);
    if p.iter().any(|v| !v.is_finite()) {
        return Err(EkfError::NotFinite);
    }
    Ok(p)
}

/// (M + Mᵀ)/2 in place.
pub fn symmetrize(m: &mut DMatrix<f64>) {
    let n = m.nrows();
    for i in 0..n {
        for j in (i + 1)..n {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}
