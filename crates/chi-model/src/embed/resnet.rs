//! The hybrid ResNet-50 of ViT-hybrid / DPT-hybrid: a ResNetV2 (BiT) root and three stages
//! of non-pre-activation bottlenecks, weight-standardised convs and GroupNorm.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::norm_groups;
use chi_nn::channel_ops::{group_norm, GroupNorm};
use chi_nn::conv::standardize_weight;
use chi_nn::conv::Conv;
use chi_nn::reduce::max_pool3x3_s2;

/// Epsilon of the weight standardisation (timm's `StdConv2dSame` in ViT-hybrid).
const WS_EPS: f64 = 1e-8;

/// A bias-free conv whose kernel is standardised on every forward.
#[derive(Debug, Clone)]
struct StdConv(Conv);

impl StdConv {
    fn new(c_in: usize, c_out: usize, k: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self(Conv::new(c_in, c_out, k, stride, false, vb)?))
    }
}

impl Module for StdConv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let w = standardize_weight(self.0.weight(), WS_EPS)?;
        self.0.forward_with(x, &w)
    }
}

/// GroupNorm with 32 groups (fewer for narrow test networks).
fn gn(c: usize, vb: VarBuilder) -> Result<GroupNorm> {
    group_norm(norm_groups(c, 32), c, 1e-5, vb)
}

/// Bottleneck: 1x1 -> 3x3 (stride) -> 1x1, GroupNorm after each, ReLU after the sum.
#[derive(Debug, Clone)]
struct Bottleneck {
    conv1: StdConv,
    norm1: GroupNorm,
    conv2: StdConv,
    norm2: GroupNorm,
    conv3: StdConv,
    norm3: GroupNorm,
    downsample: Option<(StdConv, GroupNorm)>,
}

impl Bottleneck {
    fn new(c_in: usize, mid: usize, c_out: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let downsample = if stride != 1 || c_in != c_out {
            Some((
                StdConv::new(c_in, c_out, 1, stride, vb.pp("downsample.conv"))?,
                gn(c_out, vb.pp("downsample.norm"))?,
            ))
        } else {
            None
        };
        Ok(Self {
            conv1: StdConv::new(c_in, mid, 1, 1, vb.pp("conv1"))?,
            norm1: gn(mid, vb.pp("norm1"))?,
            conv2: StdConv::new(mid, mid, 3, stride, vb.pp("conv2"))?,
            norm2: gn(mid, vb.pp("norm2"))?,
            conv3: StdConv::new(mid, c_out, 1, 1, vb.pp("conv3"))?,
            norm3: gn(c_out, vb.pp("norm3"))?,
            downsample,
        })
    }
}

impl Module for Bottleneck {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let shortcut = match &self.downsample {
            Some((conv, norm)) => norm.forward(&conv.forward(x)?)?,
            None => x.clone(),
        };
        let h = self.norm1.forward(&self.conv1.forward(x)?)?.relu()?;
        let h = self.norm2.forward(&self.conv2.forward(&h)?)?.relu()?;
        let h = self.norm3.forward(&self.conv3.forward(&h)?)?;
        (h + shortcut)?.relu()
    }
}

/// ResNetV2 root (7x7/2 conv, GroupNorm, ReLU, 3x3/2 max pool) and three stages at strides
/// 4, 8 and 16 with `4w`, `8w`, `16w` output channels.
#[derive(Debug, Clone)]
pub struct ResNet {
    root_conv: StdConv,
    root_norm: GroupNorm,
    stages: Vec<Vec<Bottleneck>>,
}

impl ResNet {
    /// Builds `root.{conv,norm}` and `stages.{k}.{b}.*` with `layers[k]` bottlenecks.
    pub fn new(layers: [usize; 3], width: usize, vb: VarBuilder) -> Result<Self> {
        let mut stages = Vec::with_capacity(3);
        let mut c_in = width;
        for (k, &n) in layers.iter().enumerate() {
            let mid = width << k;
            let c_out = 4 * mid;
            let stride = if k == 0 { 1 } else { 2 };
            let vbs = vb.pp("stages").pp(k);
            let blocks = (0..n)
                .map(|b| {
                    let (ci, s) = if b == 0 { (c_in, stride) } else { (c_out, 1) };
                    Bottleneck::new(ci, mid, c_out, s, vbs.pp(b))
                })
                .collect::<Result<Vec<_>>>()?;
            stages.push(blocks);
            c_in = c_out;
        }
        Ok(Self {
            root_conv: StdConv::new(3, width, 7, 2, vb.pp("root.conv"))?,
            root_norm: gn(width, vb.pp("root.norm"))?,
            stages,
        })
    }

    /// Returns the stage outputs at strides 4 and 8 (taps) and the stride-16 feature map.
    pub fn forward(&self, x: &Tensor) -> Result<([Tensor; 2], Tensor)> {
        let h = self
            .root_norm
            .forward(&self.root_conv.forward(x)?)?
            .relu()?;
        let mut h = max_pool3x3_s2(&h)?;
        let mut outs = Vec::with_capacity(3);
        for stage in &self.stages {
            for block in stage {
                h = block.forward(&h)?;
            }
            outs.push(h.clone());
        }
        Ok(([outs[0].clone(), outs[1].clone()], h))
    }
}
