//! RefineNet feature fusion (DPT variant): `out = RCU2(prev + RCU1(skip))`, optional bilinear
//! x2 upsampling (`align_corners = true`), 1x1 output conv.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use chi_nn::conv::Conv;

use chi_nn::resize::upsample2x;

/// Residual conv unit `x + conv2(relu(conv1(relu(x))))` (3x3 convs).
#[derive(Debug, Clone)]
pub struct ResidualConvUnit {
    conv1: Conv,
    conv2: Conv,
}

impl ResidualConvUnit {
    /// Two 3x3 convs `features -> features`.
    pub fn new(features: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            conv1: Conv::new(features, features, 3, 1, true, vb.pp("conv1"))?,
            conv2: Conv::new(features, features, 3, 1, true, vb.pp("conv2"))?,
        })
    }
}

impl Module for ResidualConvUnit {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.conv1.forward(&x.relu()?)?;
        x + self.conv2.forward(&h.relu()?)?
    }
}

/// One fusion block (parameters under `decoder.fusion.{k}`).
#[derive(Debug, Clone)]
pub struct FusionBlock {
    /// Applied to the skip input; absent in the coarsest block, which has no previous path.
    rcu1: Option<ResidualConvUnit>,
    rcu2: ResidualConvUnit,
    out_conv: Conv,
    /// `Some(align_corners)` when the block upsamples x2.
    upsample: Option<bool>,
}

impl FusionBlock {
    /// `has_prev`: whether a coarser path is added; `upsample`: x2 after fusing, with the
    /// given `align_corners`.
    pub fn new(
        features: usize,
        has_prev: bool,
        upsample: Option<bool>,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            rcu1: has_prev
                .then(|| ResidualConvUnit::new(features, vb.pp("rcu1")))
                .transpose()?,
            rcu2: ResidualConvUnit::new(features, vb.pp("rcu2"))?,
            out_conv: Conv::new(features, features, 1, 1, true, vb.pp("out_conv"))?,
            upsample,
        })
    }

    /// Fuses the reassembled `skip` with the coarser path `prev`.
    pub fn forward(&self, skip: &Tensor, prev: Option<&Tensor>) -> Result<Tensor> {
        let x = match (prev, &self.rcu1) {
            (Some(p), Some(rcu1)) => (p + rcu1.forward(skip)?)?,
            _ => skip.clone(),
        };
        let x = self.rcu2.forward(&x)?;
        let x = match self.upsample {
            Some(align_corners) => upsample2x(&x, align_corners)?,
            None => x,
        };
        self.out_conv.forward(&x)
    }
}
