//! Tracer trajectories.
