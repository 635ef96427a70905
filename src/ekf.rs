//! EKF predict and update for the team belief, and the planner's virtual update.
