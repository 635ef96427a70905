//! Simple polygons and segments in the plane: the geometry of workspaces and line of sight.
//!
//! Predicates use exact sign tests on `f64` orientations; a point on an edge counts as on the
//! polygon (polygons are closed sets), so a segment that only grazes an obstacle's corner is
//! blocked and a robot standing on the map's outline is inside it.

use nalgebra::Vector2;

/// Twice the signed area of the triangle (a, b, c): > 0 counter-clockwise.
fn orient(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>) -> f64 {
    (b - a).perp(&(c - a))
}

/// `p`, collinear with the segment [a, b], lies on it.
fn within_box(a: Vector2<f64>, b: Vector2<f64>, p: Vector2<f64>) -> bool {
    p.x >= a.x.min(b.x) && p.x <= a.x.max(b.x) && p.y >= a.y.min(b.y) && p.y <= a.y.max(b.y)
}

/// `p` lies on the closed segment [a, b].
pub(super) fn on_segment(a: Vector2<f64>, b: Vector2<f64>, p: Vector2<f64>) -> bool {
    orient(a, b, p) == 0.0 && within_box(a, b, p)
}

/// The closed segments [a, b] and [c, d] share at least one point.
pub fn segments_intersect(
    a: Vector2<f64>,
    b: Vector2<f64>,
    c: Vector2<f64>,
    d: Vector2<f64>,
) -> bool {
    let (d1, d2) = (orient(c, d, a), orient(c, d, b));
    let (d3, d4) = (orient(a, b, c), orient(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    (d1 == 0.0 && within_box(c, d, a))
        || (d2 == 0.0 && within_box(c, d, b))
        || (d3 == 0.0 && within_box(a, b, c))
        || (d4 == 0.0 && within_box(a, b, d))
}

/// The segments cross properly: each one's ends lie strictly on opposite sides of the other.
fn segments_cross(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>, d: Vector2<f64>) -> bool {
    let opposite = |x: f64, y: f64| (x > 0.0 && y < 0.0) || (x < 0.0 && y > 0.0);
    opposite(orient(c, d, a), orient(c, d, b)) && opposite(orient(a, b, c), orient(a, b, d))
}

/// Distance from `p` to the segment [a, b].
fn point_segment_distance(p: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    let ab = b - a;
    let length = ab.norm_squared();
    let t = if length > 0.0 {
        ((p - a).dot(&ab) / length).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t - p).norm()
}

/// Distance between the closed segments [a, b] and [c, d] (0 if they meet).
pub fn segment_distance(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>, d: Vector2<f64>) -> f64 {
    if segments_intersect(a, b, c, d) {
        return 0.0;
    }
    point_segment_distance(a, c, d)
        .min(point_segment_distance(b, c, d))
        .min(point_segment_distance(c, a, b))
        .min(point_segment_distance(d, a, b))
}

/// Why a vertex list is not a simple polygon.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolygonError {
    /// Fewer than three vertices.
    #[error("a polygon needs at least 3 vertices (got {0})")]
    TooFewVertices(usize),
    /// A coordinate is NaN or infinite.
    #[error("vertex {0} is not finite")]
    NotFinite(usize),
    /// Two consecutive vertices coincide (a zero-length edge).
    #[error("vertices {0} and {1} coincide")]
    RepeatedVertex(usize, usize),
    /// Two edges meet other than at their shared vertex (or overlap along it).
    #[error("not simple: edges {0} and {1} intersect")]
    SelfIntersecting(usize, usize),
    /// All vertices on one line.
    #[error("has zero area")]
    ZeroArea,
}

/// A simple polygon (no two edges meet except consecutive ones at their shared vertex), in
/// either orientation, closed (its edges belong to it). Built only by [`Polygon::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    vertices: Vec<Vector2<f64>>,
    min: Vector2<f64>,
    max: Vector2<f64>,
}

impl Polygon {
    /// Checks that `vertices` (edge i joins vertex i to vertex i + 1, the last to the first)
    /// form a simple polygon: ≥ 3 finite vertices, no zero-length edge, no two edges meeting
    /// other than consecutive ones at their shared vertex, non-zero area. O(n²) edge pairs:
    /// the service bounds n (`--max-polygon-vertices`).
    pub fn new(vertices: Vec<Vector2<f64>>) -> Result<Self, PolygonError> {
        let n = vertices.len();
        if n < 3 {
            return Err(PolygonError::TooFewVertices(n));
        }
        if let Some(i) = vertices
            .iter()
            .position(|v| !(v.x.is_finite() && v.y.is_finite()))
        {
            return Err(PolygonError::NotFinite(i));
        }
        for i in 0..n {
            if vertices[i] == vertices[(i + 1) % n] {
                return Err(PolygonError::RepeatedVertex(i, (i + 1) % n));
            }
        }
        let edge = |i: usize| (vertices[i], vertices[(i + 1) % n]);
        for i in 0..n {
            let (a, b) = edge(i);
            for j in (i + 1)..n {
                let (c, d) = edge(j);
                let adjacent = j == i + 1 || (i == 0 && j == n - 1);
                let bad = if adjacent {
                    // They share one vertex; they overlap iff the other end of either lies
                    // on the other edge (a spike folding back on itself).
                    let (shared, p, q) = if j == i + 1 { (b, a, d) } else { (a, b, c) };
                    on_segment(shared, p, q) || on_segment(shared, q, p)
                } else {
                    segments_intersect(a, b, c, d)
                };
                if bad {
                    return Err(PolygonError::SelfIntersecting(i, j));
                }
            }
        }
        let polygon = Self::unchecked(vertices);
        if polygon.signed_area() == 0.0 {
            return Err(PolygonError::ZeroArea);
        }
        Ok(polygon)
    }

    fn unchecked(vertices: Vec<Vector2<f64>>) -> Self {
        let mut min = Vector2::repeat(f64::INFINITY);
        let mut max = Vector2::repeat(f64::NEG_INFINITY);
        for v in &vertices {
            min = min.inf(v);
            max = max.sup(v);
        }
        Self { vertices, min, max }
    }

    /// An axis-aligned rectangle with corners `min` and `max` (`min < max` componentwise).
    pub fn rectangle(min: Vector2<f64>, max: Vector2<f64>) -> Result<Self, PolygonError> {
        Self::new(vec![
            min,
            Vector2::new(max.x, min.y),
            max,
            Vector2::new(min.x, max.y),
        ])
    }

    /// The vertices, as given.
    pub fn vertices(&self) -> &[Vector2<f64>] {
        &self.vertices
    }

    /// The bounding box's lower-left and upper-right corners.
    pub fn bounds(&self) -> (Vector2<f64>, Vector2<f64>) {
        (self.min, self.max)
    }

    /// Signed area (> 0 counter-clockwise), by the shoelace formula.
    pub fn signed_area(&self) -> f64 {
        let n = self.vertices.len();
        0.5 * (0..n)
            .map(|i| self.vertices[i].perp(&self.vertices[(i + 1) % n]))
            .sum::<f64>()
    }

    fn edges(&self) -> impl Iterator<Item = (Vector2<f64>, Vector2<f64>)> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| (self.vertices[i], self.vertices[(i + 1) % n]))
    }

    fn outside_box(&self, p: Vector2<f64>) -> bool {
        p.x < self.min.x || p.x > self.max.x || p.y < self.min.y || p.y > self.max.y
    }

    /// `p` is inside or on the polygon, whatever its orientation (crossing number, with
    /// points on an edge decided first).
    pub fn contains(&self, p: Vector2<f64>) -> bool {
        if self.outside_box(p) {
            return false;
        }
        let mut inside = false;
        for (a, b) in self.edges() {
            if on_segment(a, b, p) {
                return true;
            }
            // Half-open in y, so a vertex is counted once.
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) * (b.x - a.x) / (b.y - a.y);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// The closed segment [a, b] meets the polygon (crosses it, touches it, or lies inside).
    pub fn meets_segment(&self, a: Vector2<f64>, b: Vector2<f64>) -> bool {
        if a.x.max(b.x) < self.min.x
            || a.x.min(b.x) > self.max.x
            || a.y.max(b.y) < self.min.y
            || a.y.min(b.y) > self.max.y
        {
            return false;
        }
        // Both ends outside and no edge met: the segment cannot reach the interior.
        self.contains(a)
            || self.contains(b)
            || self.edges().any(|(c, d)| segments_intersect(a, b, c, d))
    }

    /// The segment [a, b] stays inside the closed polygon: both ends inside, no edge crossed
    /// properly, and its midpoint inside (a segment through a reflex vertex crosses no edge
    /// properly, yet may leave).
    pub fn contains_segment(&self, a: Vector2<f64>, b: Vector2<f64>) -> bool {
        self.contains(a)
            && self.contains(b)
            && self.contains((a + b) * 0.5)
            && !self.edges().any(|(c, d)| segments_cross(a, b, c, d))
    }

    /// Distance from the segment [a, b] to the closed polygon (0 if they meet).
    pub fn segment_distance(&self, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
        if self.meets_segment(a, b) {
            return 0.0;
        }
        self.edges()
            .map(|(c, d)| segment_distance(a, b, c, d))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vector2<f64> {
        Vector2::new(x, y)
    }

    fn square() -> Vec<Vector2<f64>> {
        vec![v(0.0, 0.0), v(2.0, 0.0), v(2.0, 2.0), v(0.0, 2.0)]
    }

    #[test]
    fn contains_in_either_orientation_and_on_the_edges() {
        let ccw = Polygon::new(square()).unwrap();
        let mut cw_vertices = square();
        cw_vertices.reverse();
        let cw = Polygon::new(cw_vertices).unwrap();
        assert!(ccw.signed_area() > 0.0 && cw.signed_area() < 0.0);
        for p in [&ccw, &cw] {
            assert!(p.contains(v(1.0, 1.0)));
            assert!(p.contains(v(0.0, 1.0)), "on an edge");
            assert!(p.contains(v(2.0, 2.0)), "a vertex");
            assert!(!p.contains(v(2.0 + 1e-12, 1.0)));
            assert!(!p.contains(v(-1.0, 1.0)));
            assert!(!p.contains(v(1.0, 3.0)));
        }
    }

    #[test]
    fn a_non_convex_polygon_contains_only_its_own_points() {
        // An L: the square [0,2]² without the upper-right quarter.
        let l = Polygon::new(vec![
            v(0.0, 0.0),
            v(2.0, 0.0),
            v(2.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 2.0),
            v(0.0, 2.0),
        ])
        .unwrap();
        assert!(l.contains(v(0.5, 1.5)));
        assert!(l.contains(v(1.5, 0.5)));
        assert!(!l.contains(v(1.5, 1.5)));
        // Both ends inside, the segment leaves through the notch.
        assert!(!l.contains_segment(v(0.5, 1.5), v(1.5, 0.5 + 1.0)));
        assert!(!l.contains_segment(v(1.5, 0.5), v(0.5, 1.9)));
        assert!(l.contains_segment(v(0.5, 0.5), v(1.5, 0.5)));
        // Through the reflex vertex (1, 1) exactly, from (0.5, 1.5) to (1.5, 0.5): inside.
        assert!(l.contains_segment(v(0.5, 1.5), v(1.5, 0.5)));
        // Through it and out: (0.5, 0.5) to (1.5, 1.5) leaves; its end is outside anyway, and
        // from (0.5, 0.5) to the corner (1.5, 1.5) minus a hair the midpoint decides.
        assert!(!l.contains_segment(v(0.5, 0.5), v(1.4, 1.4)));
    }

    #[test]
    fn invalid_vertex_lists_are_refused_with_the_reason() {
        assert_eq!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 0.0)]),
            Err(PolygonError::TooFewVertices(2))
        );
        assert_eq!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, f64::NAN), v(0.0, 1.0)]),
            Err(PolygonError::NotFinite(1))
        );
        assert_eq!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 0.0), v(1.0, 0.0), v(0.0, 1.0)]),
            Err(PolygonError::RepeatedVertex(1, 2))
        );
        // A bow tie: edges 0 and 2 cross.
        assert_eq!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 1.0), v(1.0, 0.0), v(0.0, 1.0)]),
            Err(PolygonError::SelfIntersecting(0, 2))
        );
        // A spike folding back along its own edge.
        assert!(matches!(
            Polygon::new(vec![v(0.0, 0.0), v(2.0, 0.0), v(1.0, 0.0), v(1.0, 1.0)]),
            Err(PolygonError::SelfIntersecting(..))
        ));
        // A vertex touching a non-adjacent edge.
        assert!(matches!(
            Polygon::new(vec![
                v(0.0, 0.0),
                v(2.0, 0.0),
                v(2.0, 2.0),
                v(1.0, 0.0),
                v(0.0, 2.0)
            ]),
            Err(PolygonError::SelfIntersecting(..))
        ));
        assert!(matches!(
            Polygon::new(vec![v(0.0, 0.0), v(1.0, 1.0), v(2.0, 2.0)]),
            Err(PolygonError::SelfIntersecting(..) | PolygonError::ZeroArea)
        ));
    }

    #[test]
    fn segments_meet_a_polygon_by_crossing_touching_or_lying_inside() {
        let p = Polygon::new(square()).unwrap();
        assert!(p.meets_segment(v(-1.0, 1.0), v(3.0, 1.0)), "through");
        assert!(p.meets_segment(v(0.5, 0.5), v(1.5, 1.5)), "inside");
        assert!(p.meets_segment(v(-1.0, 3.0), v(1.0, 1.0)), "one end in");
        assert!(
            p.meets_segment(v(-1.0, 1.0), v(1.0, 3.0)),
            "grazes the corner (0, 2)"
        );
        assert!(!p.meets_segment(v(-1.0, 1.0), v(1.0, 3.0 + 1e-9)));
        assert!(!p.meets_segment(v(-1.0, -1.0), v(-1.0, 3.0)));
        assert_eq!(p.segment_distance(v(-1.0, -1.0), v(-1.0, 3.0)), 1.0);
        assert_eq!(p.segment_distance(v(-1.0, 1.0), v(3.0, 1.0)), 0.0);
        assert!((p.segment_distance(v(3.0, 3.0), v(4.0, 3.0)) - 2f64.sqrt()).abs() < 1e-15);
    }
}
