//! The team's joint Gaussian belief over robot positions (Section II.A, eq. 21).

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

/// A robot's role in CLAMP-LF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Moves on its own task; its posterior uncertainty is the planning cost (eq. 19).
    Leader,
    /// Moves as planned so that the leaders are localized best.
    Follower,
}

/// A robot of the team.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    /// Name of the robot, unique among robots and anchors (the API checks it).
    pub id: String,
    /// Leader or follower.
    pub role: Role,
    /// Motion-noise covariance Qᵢ (eq. 21).
    pub motion_noise: Matrix2<f64>,
    /// A leader's own planned move for the next step; zero (ignored) for followers.
    pub control: Vector2<f64>,
}

/// A node with known position.
#[derive(Debug, Clone, PartialEq)]
pub struct Anchor {
    /// Name of the anchor, unique among robots and anchors (the API checks it).
    pub id: String,
    /// Known position (m).
    pub position: Vector2<f64>,
}

/// One joint Gaussian over all robot positions: mean (2n) and covariance (2n × 2n), robot
/// `i` at rows/columns 2i, 2i+1. Anchors are known exactly and carry no state.
#[derive(Debug, Clone, PartialEq)]
pub struct TeamBelief {
    /// The robots in state order: robot `i` is node `i` of a link.
    pub robots: Vec<Robot>,
    /// The anchors: anchor `k` is node `n + k` of a link (n robots).
    pub anchors: Vec<Anchor>,
    /// Mean positions (m), 2n entries: robot `i`'s x at 2i, y at 2i+1.
    pub mean: DVector<f64>,
    /// Symmetric positive semi-definite.
    pub covariance: DMatrix<f64>,
}

impl TeamBelief {
    /// Number of robots (leaders and followers).
    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    /// Mean position of robot `i`.
    pub fn position(&self, i: usize) -> Vector2<f64> {
        Vector2::new(self.mean[2 * i], self.mean[2 * i + 1])
    }

    /// Node `b` of a link (robots first, then anchors): `(Some(b), mean)` for a robot,
    /// `(None, position)` for anchor `b − n`. Panics past the last anchor.
    pub fn node(&self, b: usize) -> (Option<usize>, Vector2<f64>) {
        let n = self.robot_count();
        if b < n {
            (Some(b), self.position(b))
        } else {
            (None, self.anchors[b - n].position)
        }
    }

    /// Covariance block of robots `i` and `j` (Cov(p_i, p_j); the marginal when i = j).
    pub fn block(&self, i: usize, j: usize) -> Matrix2<f64> {
        self.covariance
            .fixed_view::<2, 2>(2 * i, 2 * j)
            .into_owned()
    }

    /// Indices of the leaders, in robot order.
    pub fn leaders(&self) -> impl Iterator<Item = usize> + '_ {
        self.robots
            .iter()
            .enumerate()
            .filter(|(_, r)| r.role == Role::Leader)
            .map(|(i, _)| i)
    }

    /// Indices of the followers, in robot order.
    pub fn followers(&self) -> impl Iterator<Item = usize> + '_ {
        self.robots
            .iter()
            .enumerate()
            .filter(|(_, r)| r.role == Role::Follower)
            .map(|(i, _)| i)
    }
}
