//! Measurements done alike on simulation and experiment (PHYSICS.md, "Measurements"):
//! projected area, PTV bulk velocity profiles, tracer trajectories and the front, plus the frame
//! snapshot files they are computed from.
//!
//! Frame: x downstream along the flume base, y normal to the base, z across the width; the
//! camera looks at the sidewall z = 0. Lengths in m, times in s, velocities in m/s.

pub mod area;
pub mod curve;
pub mod frames;
pub mod front;
pub mod observables;
pub mod overlap;
pub mod profiles;
pub mod repeats;
pub mod trajectories;
pub mod velocity;

pub use area::{projected_area, AreaSettings};
pub use frames::{frame_at, list_frames, ptv_frame_velocities, read_frame, write_frame, Frame};
pub use overlap::disc_rectangle_overlap;
pub use profiles::{
    compare_profiles, read_measured_profiles, simulated_profiles, write_profiles_csv,
    MeasuredPoint, ProfileComparison, ProfileRow, ProfileSettings,
};
pub use trajectories::{
    follow_tracers, read_tracers, write_trajectories_csv, Tracer, TracerTrack, TrajectorySettings,
};
pub use velocity::{bulk_velocity, depth_profile, ptv_velocity, ProfilePoint, WallFilter};
