//! The map robots move in: an optional outer boundary and obstacles; which moves are feasible
//! and which segments are in line of sight.

use nalgebra::Vector2;

use super::polygon::Polygon;

/// Where robots may be: inside `boundary` (none: the whole plane) and outside every obstacle.
/// Only obstacles block line of sight; the boundary confines moves (walls that also block
/// radio belong among the obstacles).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Workspace {
    /// The map's outline; `None`: unbounded.
    pub boundary: Option<Polygon>,
    /// Closed obstacles: a robot may not stand on, enter or cross one, nor see through it.
    pub obstacles: Vec<Polygon>,
}

impl Workspace {
    /// No boundary and no obstacle: today's empty plane.
    pub fn is_empty(&self) -> bool {
        self.boundary.is_none() && self.obstacles.is_empty()
    }

    /// `p` is inside the (closed) boundary.
    pub fn within_boundary(&self, p: Vector2<f64>) -> bool {
        self.boundary.as_ref().is_none_or(|b| b.contains(p))
    }

    /// The first obstacle that contains `p` (on its edge counts).
    pub fn obstacle_at(&self, p: Vector2<f64>) -> Option<usize> {
        self.obstacles.iter().position(|o| o.contains(p))
    }

    /// A straight move from `from` to `to` is feasible: it stays inside the boundary, and
    /// meets no obstacle (so its end point is outside every one). Staying put (`from ==
    /// to`) always is: it enters nothing, and a belief whose mean has drifted into a wall
    /// (a simulated robot's, say) must still have a move.
    pub fn move_feasible(&self, from: Vector2<f64>, to: Vector2<f64>) -> bool {
        if from == to {
            return true;
        }
        self.boundary
            .as_ref()
            .is_none_or(|b| b.contains_segment(from, to))
            && self.segment_clear(from, to)
    }

    /// The segment [a, b] meets no obstacle: line of sight.
    pub fn segment_clear(&self, a: Vector2<f64>, b: Vector2<f64>) -> bool {
        !self.obstacles.iter().any(|o| o.meets_segment(a, b))
    }

    /// The indices of `actions` whose move from `from` is feasible, in order.
    pub fn feasible_actions(&self, from: Vector2<f64>, actions: &[Vector2<f64>]) -> Vec<usize> {
        (0..actions.len())
            .filter(|&i| self.move_feasible(from, from + actions[i]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vector2<f64> {
        Vector2::new(x, y)
    }

    /// A 10 × 10 room with a wall from (4, 0) to (5, 8).
    fn room() -> Workspace {
        Workspace {
            boundary: Some(Polygon::rectangle(v(0.0, 0.0), v(10.0, 10.0)).unwrap()),
            obstacles: vec![Polygon::rectangle(v(4.0, 0.0), v(5.0, 8.0)).unwrap()],
        }
    }

    #[test]
    fn feasibility_rules() {
        let w = room();
        let actions = [
            v(0.0, 1.0),
            v(0.0, -1.0),
            v(1.0, 0.0),
            v(-1.0, 0.0),
            v(0.0, 0.0),
        ];
        // Next to the wall's west face: East ends inside the wall.
        assert_eq!(w.feasible_actions(v(3.5, 4.0), &actions), vec![0, 1, 3, 4]);
        // Off the map: from (0.5, 0.5), South and West leave the boundary.
        assert_eq!(w.feasible_actions(v(0.5, 0.5), &actions), vec![0, 2, 4]);
        // A long move whose end is free but whose segment crosses the wall.
        assert!(!w.move_feasible(v(3.0, 4.0), v(6.0, 4.0)));
        assert!(
            w.move_feasible(v(3.0, 9.0), v(6.0, 9.0)),
            "over the wall's end"
        );
        assert!(w.move_feasible(v(3.0, 4.0), v(3.0, 4.0)), "stay");
        assert!(
            w.move_feasible(v(4.5, 4.0), v(4.5, 4.0)),
            "stay, even inside a wall"
        );
        assert_eq!(w.feasible_actions(v(4.5, 4.0), &actions), vec![4]);
        assert!(Workspace::default().move_feasible(v(-1e9, 0.0), v(1e9, 0.0)));
    }

    #[test]
    fn line_of_sight_is_blocked_by_obstacles_only() {
        let w = room();
        assert!(!w.segment_clear(v(2.0, 4.0), v(7.0, 4.0)));
        assert!(w.segment_clear(v(2.0, 9.0), v(7.0, 9.0)));
        // Outside the boundary does not block.
        assert!(w.segment_clear(v(-5.0, 9.0), v(7.0, 9.0)));
        assert_eq!(w.obstacle_at(v(4.5, 1.0)), Some(0));
        assert_eq!(w.obstacle_at(v(4.0, 1.0)), Some(0), "on the wall's face");
        assert_eq!(w.obstacle_at(v(3.9, 1.0)), None);
    }
}
