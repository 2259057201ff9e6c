//! BVH ray tracer that renders stereo pairs with exact ground-truth depth.
