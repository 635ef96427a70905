//! The paper's Algorithm 1: truncated series with 3δ regulation, ACE and saltation regulation.

use super::{Regulation, RelativeGaussian};

/// Algorithm 1's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperOutcome {
    /// In [0, 1].
    pub probability: f64,
    pub regulation: Regulation,
    /// The series value before clamping, when the series was summed.
    pub raw_series: Option<f64>,
}

/// Algorithm 1 from line 6 on (the motion update has produced `relative`).
pub fn paper_probability(relative: &RelativeGaussian, range: f64, degree: u32) -> PaperOutcome {
    let _ = (relative, range, degree);
    todo!("Algorithm 1: link-prediction issue")
}
