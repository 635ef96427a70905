//! The robots' world: the map (a boundary and obstacles, simple polygons), which moves are
//! feasible in it, and links that need line of sight (`docs/planner.md`, "The robots'
//! world").

mod line_of_sight;
mod polygon;
mod workspace;

pub use line_of_sight::{
    CLEAR_SIGMAS, LOS_SAMPLES, LinkModel, SightPrediction, clear_case_bound, predict_in,
    sight_prediction,
};
pub use polygon::{Polygon, PolygonError, segment_distance, segments_intersect};
pub use workspace::Workspace;
