//! RefineNet feature fusion (DPT variant): `out = RCU2(prev + RCU1(skip))`, optional bilinear
//! x2 upsampling (`align_corners = true`), 1x1 output conv.

use candle_core::{Module, Result, Tensor};
use candle_nn::{conv2d, Conv2d, Conv2dConfig, VarBuilder};

use crate::ops::upsample2x;

/// Residual conv unit `x + conv2(relu(conv1(relu(x))))` (3x3 convs).
#[derive(Debug, Clone)]
pub struct ResidualConvUnit {
    conv1: Conv2d,
    conv2: Conv2d,
}

impl ResidualConvUnit {
    /// Two 3x3 convs `features -> features`.
    pub fn new(features: usize, vb: VarBuilder) -> Result<Self> {
        let cfg = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        Ok(Self {
            conv1: conv2d(features, features, 3, cfg, vb.pp("conv1"))?,
            conv2: conv2d(features, features, 3, cfg, vb.pp("conv2"))?,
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
    out_conv: Conv2d,
    upsample: bool,
}

impl FusionBlock {
    /// `has_prev`: whether a coarser path is added; `upsample`: x2 after fusing.
    pub fn new(features: usize, has_prev: bool, upsample: bool, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            rcu1: has_prev
                .then(|| ResidualConvUnit::new(features, vb.pp("rcu1")))
                .transpose()?,
            rcu2: ResidualConvUnit::new(features, vb.pp("rcu2"))?,
            out_conv: conv2d(features, features, 1, Default::default(), vb.pp("out_conv"))?,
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
        let x = if self.upsample { upsample2x(&x)? } else { x };
        self.out_conv.forward(&x)
    }
}
