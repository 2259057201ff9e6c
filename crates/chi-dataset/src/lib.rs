//! The chi stereo dataset format: manifest, calibration, per-frame image and depth files.
