//! DPT-style decoder shared by both views: reassemble the configured taps, fuse them coarse
//! to fine with RefineNet blocks (x2 upsampling after the finest), and predict depth at full
//! resolution (the head upsamples x2 once more; a last tap coarser than stride 4 adds
//! bilinear x2 steps of the depth map).

pub mod fusion;
pub mod head;
pub mod reassemble;

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::{ChiConfig, Tap};
use fusion::FusionBlock;
use head::{DepthHead, StereoCue, StereoReadout};
use reassemble::Reassemble;

/// The decoder (parameters under `decoder.`).
#[derive(Debug, Clone)]
pub struct Decoder {
    taps: Vec<Tap>,
    reassemble: Vec<Reassemble>,
    fusion: Vec<FusionBlock>,
    head: DepthHead,
}

impl Decoder {
    /// Builds `reassemble.{k}`, `fusion.{k}` per tap and `head`.
    pub fn new(cfg: &ChiConfig, vb: VarBuilder) -> Result<Self> {
        let dc = &cfg.decoder;
        let f = dc.features;
        let taps = dc.taps.clone();
        let mut reassemble = Vec::with_capacity(taps.len());
        let mut fusion = Vec::with_capacity(taps.len());
        for (k, tap) in taps.iter().enumerate() {
            let vbr = vb.pp("reassemble").pp(k);
            reassemble.push(match *tap {
                Tap::Embed { index } => {
                    Reassemble::features(cfg.embed.tap_channels()[index], f, vbr)?
                }
                Tap::Level { stride, .. } => {
                    Reassemble::tokens(cfg.dim, f, cfg.patch_size(), stride, vbr)?
                }
            });
            let upsample = taps
                .get(k + 1)
                .is_none_or(|next| next.stride() < tap.stride());
            let upsample = upsample.then_some(dc.align_corners);
            fusion.push(FusionBlock::new(f, k > 0, upsample, vb.pp("fusion").pp(k))?);
        }
        Ok(Self {
            taps,
            reassemble,
            fusion,
            head: DepthHead::new(
                dc,
                cfg.min_depth,
                cfg.max_depth,
                cfg.disparity_to_head
                    .then_some((cfg.disparity_head, cfg.stereo_cue_modes())),
                cfg.correlation.as_ref().is_some_and(|c| c.in_image_share),
                vb.pp("head"),
            )?,
        })
    }

    /// Depth `(B, 1, H, W)` from `levels` (tokens after each attention level; `None` where
    /// not tapped), the embedding `taps` and, with `disparity_to_head`, the stereo cue for
    /// the head; with the blend also its [`StereoReadout`] at the depth's resolution.
    pub fn forward(
        &self,
        levels: &[Option<Tensor>],
        embed_taps: &[Tensor; 2],
        grid: (usize, usize),
        cue: Option<&StereoCue>,
    ) -> Result<(Tensor, Option<StereoReadout>)> {
        let mut path: Option<Tensor> = None;
        for ((tap, re), fu) in self.taps.iter().zip(&self.reassemble).zip(&self.fusion) {
            let input = match *tap {
                Tap::Embed { index } => &embed_taps[index],
                Tap::Level { level, .. } => {
                    levels.get(level).and_then(Option::as_ref).ok_or_else(|| {
                        candle_core::Error::Msg(format!("level {level} not recorded"))
                    })?
                }
            };
            let skip = re.forward(input, grid)?;
            path = Some(fu.forward(&skip, path.as_ref())?);
        }
        let path = path.ok_or_else(|| candle_core::Error::Msg("decoder has no taps".into()))?;
        let (mut depth, mut readout) = self.head.forward_with_readout(&path, cue)?;
        let last = self.taps.last().map_or(4, Tap::stride);
        for _ in 0..(last / 4).trailing_zeros() {
            depth = self.head.upsample_depth(&depth)?;
            readout = readout
                .map(|r| self.head.upsample_readout(&r))
                .transpose()?;
        }
        Ok((depth, readout))
    }
}
