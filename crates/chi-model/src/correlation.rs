//! A stride-4 correlation readout of disparity along image rows (a DispNetC-style cost
//! volume on the stem features), the depth head's stereo cue with [`ChiConfig::correlation`]
//! in place of the attention's (not in the paper).
//!
//! The master's and the reference's stride-4 stem features go through one shared 3x3 conv
//! (`correlation.proj`, `channels` outputs); for every disparity step `d` in `0..levels`
//! (`d * 4` pixels) the cost is `<f_m(y, x), f_r(y, x - d)> / sqrt(channels)`, steps that
//! leave the reference image are masked, a softmax over the steps gives each pixel a
//! distribution, and its mean is the disparity (a soft argmin: sub-step precision, a
//! gradient to the features from the first step). The cue's peak is the largest step weight.
//! Valid only where a master pixel's match lies on its row to its left: a rectified pinhole
//! rig ([`chi_geometry::StereoRig::has_disparity`], checked by training).

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::{ChiConfig, CorrelationConfig};
use crate::dcr_block::LOG_DISPARITY_FLOOR;
use crate::decoder::head::StereoCue;
use chi_nn::conv::Conv;

/// Stride of the stem features the correlation compares (the stem's first tap).
pub const CORRELATION_STRIDE: usize = 4;

/// The correlation readout (parameters `correlation.proj.{weight,bias}`).
#[derive(Debug, Clone)]
pub struct Correlation {
    proj: Conv,
    levels: usize,
    channels: usize,
    patch: usize,
}

impl Correlation {
    /// Builds the shared projection of the stride-4 stem tap.
    pub fn new(cfg: &ChiConfig, corr: &CorrelationConfig, vb: VarBuilder) -> Result<Self> {
        let c_in = cfg.embed.tap_channels()[0];
        Ok(Self {
            proj: Conv::new(c_in, corr.channels, 3, 1, true, vb.pp("proj"))?,
            levels: corr.levels,
            channels: corr.channels,
            patch: cfg.patch_size(),
        })
    }

    /// The step weights `(B, levels, h, w)` of master pixel features against the reference
    /// ones, from the stride-4 taps of both views stacked `(2B, C, h, w)` (masters first).
    pub fn weights(&self, taps: &Tensor) -> Result<Tensor> {
        let feats = self.proj.forward(taps)?;
        let (b2, k, h, w) = feats.dims4()?;
        let b = b2 / 2;
        let (fm, fr) = (feats.narrow(0, 0, b)?, feats.narrow(0, b, b)?);
        let levels = self.levels.min(w);
        let scale = 1.0 / (self.channels as f64).sqrt();
        let mut costs = Vec::with_capacity(levels);
        for d in 0..levels {
            let shifted = if d == 0 {
                fr.clone()
            } else {
                let pad = Tensor::zeros((b, k, h, d), fr.dtype(), fr.device())?;
                Tensor::cat(&[&pad, &fr.narrow(3, 0, w - d)?], 3)?
            };
            costs.push((&fm * shifted)?.sum_keepdim(1)?.affine(scale, 0.0)?);
        }
        let cost = Tensor::cat(&costs, 1)?;
        cost.broadcast_add(&outside_bias(levels, h, w, cost.device())?)
            .and_then(|c| candle_nn::ops::softmax(&c, 1))
    }

    /// The [`StereoCue`] of one mode: `ln` of the mean disparity in patches (softened like the
    /// attention's, [`LOG_DISPARITY_FLOOR`]) and the peak step weight, at stride 4.
    pub fn cue(&self, taps: &Tensor) -> Result<StereoCue> {
        let p = self.weights(taps)?;
        let (b, levels, _, _) = p.dims4()?;
        let steps: Vec<f32> = (0..levels)
            .map(|d| (d * CORRELATION_STRIDE) as f32 / self.patch as f32)
            .collect();
        let steps = Tensor::from_vec(steps, (1, levels, 1, 1), p.device())?;
        let disparity = p.broadcast_mul(&steps)?.sum_keepdim(1)?;
        let log_disparity = disparity
            .sqr()?
            .affine(1.0, LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR)?
            .log()?
            .affine(0.5, 0.0)?;
        Ok(StereoCue {
            log_disparity,
            peak: p.max_keepdim(1)?,
            present: Tensor::ones((b, 1, 1, 1), DType::F32, p.device())?,
        })
    }
}

/// `(1, levels, h, w)`: 0 where step `d` stays inside the reference image (`x >= d`), a large
/// negative bias where it leaves it.
fn outside_bias(levels: usize, h: usize, w: usize, dev: &candle_core::Device) -> Result<Tensor> {
    let mut bias = vec![0f32; levels * h * w];
    for d in 0..levels {
        for y in 0..h {
            for x in 0..d.min(w) {
                bias[(d * h + y) * w + x] = -1e4;
            }
        }
    }
    Tensor::from_vec(bias, (1, levels, h, w), dev)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::VarMap;

    /// A correlation on a micro config whose projection is the identity (centre tap 1).
    fn identity_correlation(levels: usize) -> (Correlation, usize) {
        let cfg = crate::presets::micro();
        let c = cfg.embed.tap_channels()[0];
        let corr = CorrelationConfig {
            levels,
            channels: c,
        };
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = Correlation::new(&cfg, &corr, vb.pp("correlation")).unwrap();
        let mut w = vec![0f32; c * c * 9];
        for i in 0..c {
            w[(i * c + i) * 9 + 4] = 1.0;
        }
        let data = varmap.data().lock().unwrap();
        data["correlation.proj.weight"]
            .set(&Tensor::from_vec(w, (c, c, 3, 3), &Device::Cpu).unwrap())
            .unwrap();
        let bias = data["correlation.proj.bias"]
            .as_tensor()
            .zeros_like()
            .unwrap();
        data["correlation.proj.bias"].set(&bias).unwrap();
        (model, c)
    }

    #[test]
    fn a_reference_shifted_by_two_steps_reads_as_eight_pixels_and_cannot_look_outside() {
        let (corr, c) = identity_correlation(6);
        let (h, w) = (3, 16);
        // sharp pseudo-random features (a fixed LCG): a match scores far above every other step
        let mut state = 12345u32;
        let values: Vec<f32> = (0..c * h * w)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                ((state >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 40.0
            })
            .collect();
        let master = Tensor::from_vec(values, (1, c, h, w), &Device::Cpu).unwrap();
        // reference(x) = master(x + 2): master pixel x matches reference x - 2
        let reference = Tensor::cat(
            &[
                &master.narrow(3, 2, w - 2).unwrap(),
                &Tensor::zeros((1, c, h, 2), DType::F32, &Device::Cpu).unwrap(),
            ],
            3,
        )
        .unwrap();
        let taps = Tensor::cat(&[&master, &reference], 0).unwrap();
        let p = corr.weights(&taps).unwrap();
        assert_eq!(p.dims(), [1, 6, h, w]);
        let p3: Vec<Vec<Vec<f32>>> = p.squeeze(0).unwrap().to_vec3().unwrap();
        // step 2 dominates where the match exists (x >= 2, away from the zero-padded edge)
        for y in 0..h {
            for x in 4..w - 2 {
                assert!(p3[2][y][x] > 0.99, "x {x}: {}", p3[2][y][x]);
            }
            // no weight on steps whose reference column would be left of the image
            for d in 1..6 {
                for x in 0..d {
                    assert!(p3[d][y][x] < 1e-6, "d {d} x {x}");
                }
            }
        }
        // 2 steps of 4 px = 8 px; micro has 8 px patches: ln(1 patch) = 0 (floor 1/16)
        let cue = corr.cue(&taps).unwrap();
        let ld: Vec<Vec<f32>> = cue
            .log_disparity
            .squeeze(0)
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec2()
            .unwrap();
        let expected = 0.5 * (1.0f32 + (LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR) as f32).ln();
        assert_eq!(corr.patch, 8);
        for row in &ld {
            for &v in &row[4..w - 2] {
                assert!((v - expected).abs() < 1e-2, "{v} {expected}");
            }
        }
        let peak: Vec<f32> = cue.peak.flatten_all().unwrap().to_vec1().unwrap();
        assert!(peak
            .iter()
            .all(|&v| v <= 1.0 + 1e-6 && v >= 1.0 / 6.0 - 1e-6));
    }
}
