//! Depth head: conv3x3 `F -> F/2`, bilinear x2, conv3x3 `-> C_head`, ReLU, conv1x1 `-> 1`,
//! and the mapping of the output to depth.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::config::DecoderConfig;
use chi_nn::conv::Conv;
use chi_nn::resize::upsample2x;

/// The depth head (parameters `decoder.head.{conv1,conv2,conv3}`).
///
/// Mapping (Monodepth2's disparity scaling): with `s = sigmoid(conv3(...))` in `(0, 1)`,
/// `1 / depth = 1 / max_depth + (1 / min_depth - 1 / max_depth) * s`, so depth lies in
/// `(min_depth, max_depth)` and is linear in inverse depth. The last conv's bias starts at
/// the logit of [`initial_depth`] (the geometric mean of the range, 3.2 m for 0.1-100 m):
/// the sigmoid's midpoint would start every pixel at ~2 `min_depth` (0.2 m), disparities of
/// tens of pixels that small models took hundreds of steps to leave.
#[derive(Debug, Clone)]
pub struct DepthHead {
    conv1: Conv,
    conv2: Conv,
    conv3: Conv,
    align_corners: bool,
    min_disp: f64,
    max_disp: f64,
}

/// The depth every pixel starts near: `sqrt(min_depth * max_depth)`.
pub fn initial_depth(min_depth: f64, max_depth: f64) -> f64 {
    (min_depth * max_depth).sqrt()
}

/// The sigmoid input that maps to [`initial_depth`].
fn initial_logit(min_depth: f64, max_depth: f64) -> f64 {
    let (lo, hi) = (1.0 / max_depth, 1.0 / min_depth);
    let s = (1.0 / initial_depth(min_depth, max_depth) - lo) / (hi - lo);
    (s / (1.0 - s)).ln()
}

impl DepthHead {
    /// Builds the head for the decoder settings and the depth range.
    pub fn new(
        cfg: &DecoderConfig,
        min_depth: f64,
        max_depth: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        let half = (cfg.features / 2).max(1);
        Ok(Self {
            conv1: Conv::new(cfg.features, half, 3, 1, true, vb.pp("conv1"))?,
            conv2: Conv::new(half, cfg.head_channels, 3, 1, true, vb.pp("conv2"))?,
            conv3: Conv::with_bias_init(
                cfg.head_channels,
                1,
                1,
                1,
                Some(Init::Const(initial_logit(min_depth, max_depth))),
                vb.pp("conv3"),
            )?,
            align_corners: cfg.align_corners,
            min_disp: 1.0 / max_depth,
            max_disp: 1.0 / min_depth,
        })
    }

    /// Bilinear x2 upsampling of a depth map (interpolated in inverse depth, which the head
    /// predicts linearly).
    pub fn upsample_depth(&self, depth: &Tensor) -> Result<Tensor> {
        upsample2x(&depth.recip()?, self.align_corners)?.recip()
    }

    /// Maps `s` in `(0, 1)` to depth (see the type's doc).
    pub fn depth_from_sigmoid(&self, s: &Tensor) -> Result<Tensor> {
        s.affine(self.max_disp - self.min_disp, self.min_disp)?
            .recip()
    }
}

impl Module for DepthHead {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = upsample2x(&self.conv1.forward(x)?, self.align_corners)?;
        let h = self.conv2.forward(&h)?.relu()?;
        let s = candle_nn::ops::sigmoid(&self.conv3.forward(&h)?)?;
        self.depth_from_sigmoid(&s)
    }
}
