//! The DEM engine.
