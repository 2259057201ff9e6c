//! DPT reassemble: tokens -> readout "project" (concat cls, Linear + GELU) -> reshape ->
//! 1x1 conv -> resample (strided conv down, transposed conv up); embedding feature maps
//! get a 3x3 conv to the fusion width.

use candle_core::{Module, Result, Tensor};
use candle_nn::{conv_transpose2d, ConvTranspose2d, ConvTranspose2dConfig, VarBuilder};

use chi_nn::channel_ops::{linear, Linear};
use chi_nn::conv::Conv;

/// Change of resolution from the token grid to the tap's stride.
#[derive(Debug, Clone)]
enum Resample {
    Identity,
    Down(Conv),
    Up(ConvTranspose2d),
}

/// The two kinds of reassemble stage.
#[derive(Debug, Clone)]
enum Kind {
    /// From tokens: `readout: 2D -> D`, `proj: D -> F` 1x1, resampling.
    Tokens {
        readout: Linear,
        proj: Conv,
        resample: Resample,
    },
    /// From a patch-embedding feature map: `conv: C -> F` 3x3.
    Features { conv: Conv },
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
            Resample::Down(Conv::new(
                features,
                features,
                3,
                stride / patch,
                true,
                vb.pp("resample"),
            )?)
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
            proj: Conv::new(dim, features, 1, 1, true, vb.pp("proj"))?,
            resample,
        }))
    }

    /// Feature-map reassemble from `channels` to `features`.
    pub fn features(channels: usize, features: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self(Kind::Features {
            conv: Conv::new(channels, features, 3, 1, false, vb.pp("conv"))?,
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
                    .apply(&chi_nn::gelu::gelu)?;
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
