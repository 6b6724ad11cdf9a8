//! Velocity depth profiles.
