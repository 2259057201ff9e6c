//! Depth head: conv3x3 `F -> F/2`, bilinear x2, conv3x3 `-> 32`, ReLU, conv1x1 `-> 1`, and
//! the mapping of the output to depth.

use candle_core::{Module, Result, Tensor};
use candle_nn::{conv2d, Conv2d, Conv2dConfig, VarBuilder};

use crate::ops::upsample2x;

/// Channels of the penultimate head layer (DPT).
const HEAD_CHANNELS: usize = 32;

/// The depth head (parameters `decoder.head.{conv1,conv2,conv3}`).
///
/// Mapping (Monodepth2's disparity scaling): with `s = sigmoid(conv3(...))` in `(0, 1)`,
/// `1 / depth = 1 / max_depth + (1 / min_depth - 1 / max_depth) * s`, so depth lies in
/// `(min_depth, max_depth)` and is linear in inverse depth.
#[derive(Debug, Clone)]
pub struct DepthHead {
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    min_disp: f64,
    max_disp: f64,
}

impl DepthHead {
    /// Builds the head for `features` input channels and the depth range.
    pub fn new(features: usize, min_depth: f64, max_depth: f64, vb: VarBuilder) -> Result<Self> {
        let cfg = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let half = (features / 2).max(1);
        Ok(Self {
            conv1: conv2d(features, half, 3, cfg, vb.pp("conv1"))?,
            conv2: conv2d(half, HEAD_CHANNELS, 3, cfg, vb.pp("conv2"))?,
            conv3: conv2d(HEAD_CHANNELS, 1, 1, Default::default(), vb.pp("conv3"))?,
            min_disp: 1.0 / max_depth,
            max_disp: 1.0 / min_depth,
        })
    }

    /// Maps `s` in `(0, 1)` to depth (see the type's doc).
    pub fn depth_from_sigmoid(&self, s: &Tensor) -> Result<Tensor> {
        s.affine(self.max_disp - self.min_disp, self.min_disp)?
            .recip()
    }
}

impl Module for DepthHead {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = upsample2x(&self.conv1.forward(x)?)?;
        let h = self.conv2.forward(&h)?.relu()?;
        let s = candle_nn::ops::sigmoid(&self.conv3.forward(&h)?)?;
        self.depth_from_sigmoid(&s)
    }
}
