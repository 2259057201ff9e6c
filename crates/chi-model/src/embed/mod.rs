//! Patch embedding shared by both views: a backbone (hybrid ResNet-50 or light stem) and a
//! 1x1 projection to the token width.

pub mod resnet;
pub mod stem;

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::EmbedConfig;
use chi_nn::conv::Conv;
use resnet::ResNet;
use stem::ConvStem;

/// Largest group count `<= max` (a power of two) dividing `channels`.
pub(crate) fn norm_groups(channels: usize, max: usize) -> usize {
    let mut g = max;
    while g > 1 && !channels.is_multiple_of(g) {
        g /= 2;
    }
    g
}

/// The convolutional backbone.
#[derive(Debug, Clone)]
enum Backbone {
    Resnet(ResNet),
    Stem(ConvStem),
}

/// Output of the patch embedding.
#[derive(Debug, Clone)]
pub struct Embedded {
    /// Patch tokens `(B, N, D)` in row-major grid order.
    pub tokens: Tensor,
    /// Feature maps at strides 4 and 8 for the decoder.
    pub taps: [Tensor; 2],
    /// Token grid `(rows, cols)`.
    pub grid: (usize, usize),
}

/// Backbone + `proj` (1x1 conv to `dim`); parameters live under `embed.`.
#[derive(Debug, Clone)]
pub struct PatchEmbed {
    backbone: Backbone,
    proj: Conv,
}

impl PatchEmbed {
    /// Builds `resnet.*` or `stem.*` and `proj.*`.
    pub fn new(cfg: &EmbedConfig, dim: usize, vb: VarBuilder) -> Result<Self> {
        let backbone = match cfg {
            EmbedConfig::Resnet { layers, width } => {
                Backbone::Resnet(ResNet::new(*layers, *width, vb.pp("resnet"))?)
            }
            EmbedConfig::Stem { widths } => Backbone::Stem(ConvStem::new(widths, vb.pp("stem"))?),
        };
        let proj = Conv::new(cfg.out_channels(), dim, 1, 1, true, vb.pp("proj"))?;
        Ok(Self { backbone, proj })
    }

    /// Embeds normalised NCHW images.
    pub fn forward(&self, x: &Tensor) -> Result<Embedded> {
        let (taps, feat) = match &self.backbone {
            Backbone::Resnet(r) => r.forward(x)?,
            Backbone::Stem(s) => s.forward(x)?,
        };
        let feat = self.proj.forward(&feat)?;
        let (_, _, gh, gw) = feat.dims4()?;
        let tokens = feat.flatten_from(2)?.transpose(1, 2)?.contiguous()?;
        Ok(Embedded {
            tokens,
            taps,
            grid: (gh, gw),
        })
    }
}
