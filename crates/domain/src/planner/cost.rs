//! The cost of one link state (eq. 19): trace of the leaders' posterior covariance block.

use std::sync::OnceLock;

use nalgebra::DMatrix;

use crate::ekf;
use crate::measurement::LinkJacobian;

/// The predicted (pre-measurement) belief P⁺ = P + blockdiag(Qᵢ), with its information
/// matrix when P⁺ is positive definite, and the leaders' coordinates.
#[derive(Debug, Clone)]
pub struct PredictedPrior {
    /// P⁺ (2n × 2n), robot `i` at rows/columns 2i, 2i+1.
    pub covariance: DMatrix<f64>,
    /// (P⁺)⁻¹, or `None` if P⁺ is not positive definite: computed on first use, since a
    /// plan priced from the shared state table never needs it (~2 % of a paper-team plan).
    information: OnceLock<Option<DMatrix<f64>>>,
    /// Rows/columns 2i, 2i+1 of every leader i.
    pub leader_coords: Vec<usize>,
}

impl PredictedPrior {
    /// The prior P⁺ = `covariance` with the robot indices of the `leaders`; (P⁺)⁻¹ is computed
    /// on first use.
    pub fn new(covariance: DMatrix<f64>, leaders: impl IntoIterator<Item = usize>) -> Self {
        let leader_coords = leaders
            .into_iter()
            .flat_map(|i| [2 * i, 2 * i + 1])
            .collect();
        Self {
            covariance,
            information: OnceLock::new(),
            leader_coords,
        }
    }

    /// (P⁺)⁻¹ if P⁺ is positive definite and well enough conditioned to invert
    /// ([`ekf::information_matrix`]); the covariance-form methods serve the others.
    pub fn information(&self) -> Option<&DMatrix<f64>> {
        self.information
            .get_or_init(|| ekf::information_matrix(&self.covariance))
            .as_ref()
    }

    /// Trace of the leaders' block of `p`.
    pub fn leader_trace(&self, p: &DMatrix<f64>) -> f64 {
        self.leader_coords.iter().map(|&c| p[(c, c)]).sum()
    }

    /// The posterior covariance with exactly `present` links measured.
    pub fn posterior<'l>(
        &self,
        present: impl IntoIterator<Item = &'l LinkJacobian>,
    ) -> Result<DMatrix<f64>, ekf::EkfError> {
        let links: Vec<LinkJacobian> = present.into_iter().copied().collect();
        // The information form (cached (P⁺)⁻¹) when it factors; the covariance form otherwise.
        match self.information() {
            Some(info) => ekf::posterior_from_information(info.clone(), &links)
                .or_else(|_| ekf::covariance_form_update(&self.covariance, &links)),
            None => ekf::covariance_form_update(&self.covariance, &links),
        }
    }

    /// Cost (eq. 19) of the state in which exactly `present` links are measured.
    pub fn cost<'l>(
        &self,
        present: impl IntoIterator<Item = &'l LinkJacobian>,
    ) -> Result<f64, ekf::EkfError> {
        Ok(self.leader_trace(&self.posterior(present)?))
    }
}
