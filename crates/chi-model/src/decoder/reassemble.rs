//! DPT reassemble: tokens -> readout "project" (concat cls, Linear + GELU) -> reshape ->
//! 1x1 conv -> resample (strided conv down, transposed conv up); embedding feature maps
//! get a 3x3 conv to the fusion width.

use candle_core::{Module, Result, Tensor};
use candle_nn::{
    conv2d, conv2d_no_bias, conv_transpose2d, linear, Conv2d, Conv2dConfig, ConvTranspose2d,
    ConvTranspose2dConfig, Linear, VarBuilder,
};

/// Change of resolution from the token grid to the tap's stride.
#[derive(Debug, Clone)]
enum Resample {
    Identity,
    Down(Conv2d),
    Up(ConvTranspose2d),
}

/// The two kinds of reassemble stage.
#[derive(Debug, Clone)]
enum Kind {
    /// From tokens: `readout: 2D -> D`, `proj: D -> F` 1x1, resampling.
    Tokens {
        readout: Linear,
        proj: Conv2d,
        resample: Resample,
    },
    /// From a patch-embedding feature map: `conv: C -> F` 3x3.
    Features { conv: Conv2d },
}

/// One reassemble stage (parameters under `decoder.reassemble.{k}`).
#[derive(Debug, Clone)]
pub struct Reassemble(Kind);

impl Reassemble {
    /// Token reassemble from width `dim` to `features` at `stride` for `patch` size.
    pub fn tokens(
        dim: usize,
        features: usize,
        patch: usize,
        stride: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let resample = if stride == patch {
            Resample::Identity
        } else if stride > patch {
            let cfg = Conv2dConfig {
                padding: 1,
                stride: stride / patch,
                ..Default::default()
            };
            Resample::Down(conv2d(features, features, 3, cfg, vb.pp("resample"))?)
        } else {
            let k = patch / stride;
            let cfg = ConvTranspose2dConfig {
                stride: k,
                ..Default::default()
            };
            Resample::Up(conv_transpose2d(
                features,
                features,
                k,
                cfg,
                vb.pp("resample"),
            )?)
        };
        Ok(Self(Kind::Tokens {
            readout: linear(2 * dim, dim, vb.pp("readout"))?,
            proj: conv2d(dim, features, 1, Default::default(), vb.pp("proj"))?,
            resample,
        }))
    }

    /// Feature-map reassemble from `channels` to `features`.
    pub fn features(channels: usize, features: usize, vb: VarBuilder) -> Result<Self> {
        let cfg = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        Ok(Self(Kind::Features {
            conv: conv2d_no_bias(channels, features, 3, cfg, vb.pp("conv"))?,
        }))
    }

    /// Reassembles `x`: tokens `(B, 1+N, D)` on `grid`, or a feature map `(B, C, H, W)`.
    pub fn forward(&self, x: &Tensor, grid: (usize, usize)) -> Result<Tensor> {
        match &self.0 {
            Kind::Features { conv } => conv.forward(x),
            Kind::Tokens {
                readout,
                proj,
                resample,
            } => {
                let (b, n1, d) = x.dims3()?;
                let patches = x.narrow(1, 1, n1 - 1)?;
                let cls = x.narrow(1, 0, 1)?.broadcast_as((b, n1 - 1, d))?;
                let t = readout
                    .forward(&Tensor::cat(&[&patches, &cls], 2)?)?
                    .gelu_erf()?;
                let img = t.transpose(1, 2)?.reshape((b, d, grid.0, grid.1))?;
                let img = proj.forward(&img)?;
                match resample {
                    Resample::Identity => Ok(img),
                    Resample::Down(c) => c.forward(&img),
                    Resample::Up(c) => c.forward(&img),
                }
            }
        }
    }
}
