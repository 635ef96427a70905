//! Measurement models: relative position (eq. 22, Jacobian eq. 24) and range (eq. 23,
//! Jacobian eq. 25), for robot–robot and robot–anchor links.

use nalgebra::Matrix2;

/// Which sensor the team carries, with its noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MeasurementModel {
    /// z = p_i − p_j + v, v ~ N(0, noise) (eq. 22).
    RelativePosition { noise: Matrix2<f64> },
    /// z = ‖p_i − p_j‖ + v, v ~ N(0, noise_variance) (eq. 23).
    Range { noise_variance: f64 },
}
