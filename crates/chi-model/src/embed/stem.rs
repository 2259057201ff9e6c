//! Light convolutional stem: stride-2 3x3 conv + GroupNorm + ReLU per stage.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use chi_nn::channel_ops::{group_norm, GroupNorm};

use chi_nn::conv::Conv;

use super::norm_groups;

/// One stride-2 stage of the stem.
#[derive(Debug, Clone)]
struct StemStage {
    conv: Conv,
    norm: GroupNorm,
}

/// The light stem; stage `k` outputs stride `2^(k+1)`.
#[derive(Debug, Clone)]
pub struct ConvStem {
    stages: Vec<StemStage>,
}

impl ConvStem {
    /// Builds stages `stem.{k}.conv`, `stem.{k}.norm` with the given output widths.
    pub fn new(widths: &[usize], vb: VarBuilder) -> Result<Self> {
        let mut stages = Vec::with_capacity(widths.len());
        let mut c_in = 3;
        for (k, &c) in widths.iter().enumerate() {
            let vb = vb.pp(k);
            stages.push(StemStage {
                conv: Conv::new(c_in, c, 3, 2, false, vb.pp("conv"))?,
                norm: group_norm(norm_groups(c, 8), c, 1e-5, vb.pp("norm"))?,
            });
            c_in = c;
        }
        Ok(Self { stages })
    }

    /// Returns the taps at strides 4 and 8 and the final feature map.
    pub fn forward(&self, x: &Tensor) -> Result<([Tensor; 2], Tensor)> {
        let mut outs = Vec::with_capacity(self.stages.len());
        let mut h = x.clone();
        for s in &self.stages {
            h = s.norm.forward(&s.conv.forward(&h)?)?.relu()?;
            outs.push(h.clone());
        }
        Ok(([outs[1].clone(), outs[2].clone()], h))
    }
}
