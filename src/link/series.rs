//! The truncated Provost–Mathai series, eq. (10) with (7)–(8), p = 2, A = I.

use super::RelativeGaussian;

/// A truncated series value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesValue {
    /// The truncated sum itself; may lie far outside [0, 1] (Fig. 2E–H).
    pub raw: f64,
}

impl SeriesValue {
    /// The raw value clamped to [0, 1] (NaN → 0).
    pub fn clamped(&self) -> f64 {
        super::clamp_probability(self.raw)
    }
}

/// Eq. (10) summed to `degree`.
pub fn series_probability(relative: &RelativeGaussian, range: f64, degree: u32) -> SeriesValue {
    let _ = (relative, range, degree);
    todo!("series: link-prediction issue")
}
