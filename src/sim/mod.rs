//! A simulated CLAMP-LF world and the loop that drives a planner (simulation issue).
