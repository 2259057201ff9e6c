//! Depth-cue rectification (DCR) block: master tokens retrieve reference tokens through
//! polarized GPCA and are blended by Heat (`t += Heat * MLP([t, t'])`); then both views
//! run a self-attention layer.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::ChiConfig;
use crate::gpca::Gpca;
use crate::heat::Heat;
use crate::polarized::PolarizedAttention;
use crate::vit_layer::Mlp;
use crate::vit_layer::SaBlock;
use chi_nn::layer_norm::LayerNorm;
use chi_nn::reduce::argmin_onehot;
use chi_nn::softmax::softmax;

/// Everything the cross-attention computed, for introspection and the loss mask.
#[derive(Debug, Clone)]
pub struct CaTrace {
    /// Content attention per mode `(B, s, N, N)` (queries x keys, patch tokens only).
    pub content: Tensor,
    /// Positional attention `(B', N, N)` (`B' = 1` without a key mask); `None` in mode `none`.
    pub positional: Option<Tensor>,
    /// Combined attention per mode `(B, s, N, N)`.
    pub combined: Tensor,
    /// Entropy of the combined attention per mode `(B, s, N)`.
    pub entropy: Tensor,
    /// Heat of every patch token `(B, N)`.
    pub heat: Tensor,
}

/// Polarized gated positional cross-attention with Heat blending.
#[derive(Debug, Clone)]
pub struct CrossAttention {
    norm_q: LayerNorm,
    norm_k: LayerNorm,
    polar: PolarizedAttention,
    gpca: Gpca,
    heat: Heat,
    blend: Mlp,
    match_offset: bool,
    offset_window: Option<usize>,
}

impl CrossAttention {
    /// Builds `norm_q`, `norm_k`, `polar`, `gpca`, `heat`, `blend`.
    pub fn new(cfg: &ChiConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.dim;
        let offsets = if cfg.match_offset {
            2 * cfg.polarized.modes
        } else {
            0
        };
        Ok(Self {
            norm_q: LayerNorm::new(d, cfg.layer_norm_eps, vb.pp("norm_q"))?,
            norm_k: LayerNorm::new(d, cfg.layer_norm_eps, vb.pp("norm_k"))?,
            polar: PolarizedAttention::new(&cfg.polarized, d, vb.pp("polar"))?,
            gpca: Gpca::new(&cfg.gpca, cfg.train_grid(), vb.pp("gpca"))?,
            heat: Heat::new(&cfg.heat, vb.pp("heat"))?,
            blend: Mlp::new(2 * d + offsets, cfg.mlp_ratio * d, d, vb.pp("blend"))?,
            match_offset: cfg.match_offset,
            offset_window: cfg.match_offset_window,
        })
    }

    /// The polarized attention parameters.
    pub fn polar(&self) -> &PolarizedAttention {
        &self.polar
    }

    /// The GPCA parameters.
    pub fn gpca(&self) -> &Gpca {
        &self.gpca
    }

    /// Rectifies `master` `(B, 1+N, D)` with `reference` `(B, 1+N, D)` on token `grid`.
    /// Scores are computed on layer-normed tokens, values are the raw reference tokens.
    /// `key_bias` `(B, N)` is an additive bias (0 / [`chi_nn::softmax::MASK_BIAS`]) for keys
    /// outside the fisheye circle.
    pub fn forward(
        &self,
        master: &Tensor,
        reference: &Tensor,
        grid: (usize, usize),
        key_bias: Option<&Tensor>,
    ) -> Result<(Tensor, CaTrace)> {
        let (b, n1, _) = master.dims3()?;
        if n1 < 2 || reference.dims() != master.dims() {
            candle_core::bail!(
                "cross-attention: master {:?} and reference {:?} need the same (B, 1 + N, D), N >= 1",
                master.dims(),
                reference.dims()
            );
        }
        let n = n1 - 1;
        let dev = master.device();
        let m_patch = master.narrow(1, 1, n)?;
        let r_cls = reference.narrow(1, 0, 1)?;
        let r_patch = reference.narrow(1, 1, n)?;
        let q = self.norm_q.forward(&m_patch)?;
        let k = self.norm_k.forward(&r_patch)?;

        let key = key_bias.map(|kb| kb.reshape((b, 1, 1, n))).transpose()?;
        let zone = self
            .gpca
            .zone_bias(grid, dev)?
            .map(|z| z.reshape((1, 1, n, n)))
            .transpose()?;
        let bias = match (key, zone) {
            (Some(a), Some(z)) => Some(a.broadcast_add(&z)?),
            (a, z) => a.or(z),
        };
        let mask = |x: Tensor| -> Result<Tensor> {
            match &bias {
                Some(bias) => x.broadcast_add(bias),
                None => Ok(x),
            }
        };
        let content = softmax(&mask(self.polar.content_scores(&q, &k)?)?)?;
        let positional = match self.gpca.positional_scores(grid, dev)? {
            Some(p) => Some(softmax(&mask(p.reshape((1, 1, n, n))?)?.squeeze(1)?)?),
            None => None,
        };
        let combined = self.gpca.combine(&content, positional.as_ref())?;
        let entropy = self.heat.entropy(&combined)?;
        let lowest = (&entropy * argmin_onehot(&entropy)?)?.sum(1)?;
        let heat = self.heat.heat(&lowest, n)?;
        let retrieved = self.polar.retrieve(&combined, &r_patch, &entropy)?;

        let retrieved = Tensor::cat(&[&r_cls, &retrieved], 1)?;
        let ones = Tensor::ones((b, 1), heat.dtype(), dev)?;
        let heat_all = Tensor::cat(&[&ones, &heat], 1)?.unsqueeze(2)?;
        let mut inputs = vec![master.clone(), retrieved];
        if self.match_offset {
            inputs.push(match_offsets(&combined, grid, self.offset_window)?);
        }
        let update = self.blend.forward(&Tensor::cat(&inputs, 2)?)?;
        let out = (master + update.broadcast_mul(&heat_all)?)?;
        Ok((
            out,
            CaTrace {
                content,
                positional,
                combined,
                entropy,
                heat,
            },
        ))
    }
}

/// Softening of [`log_disparity`] (patches): offsets below it read as about this far.
pub const LOG_DISPARITY_FLOOR: f64 = 1.0 / 16.0;

/// The log of the attention-weighted key offset's length per mode on the token grid `(B, s,
/// rows, cols)`: `0.5 ln(ox^2 + oy^2 + e^2)` with `(ox, oy)` of [`match_offsets`] (patches,
/// in the same `window`) and `e` = [`LOG_DISPARITY_FLOOR`].
pub fn log_disparity(
    combined: &Tensor,
    grid: (usize, usize),
    window: Option<usize>,
) -> Result<Tensor> {
    let (b, s, n, _) = combined.dims4()?;
    let offsets = match_offsets(combined, grid, window)?.narrow(1, 1, n)?;
    let (ox, oy) = (offsets.narrow(2, 0, s)?, offsets.narrow(2, s, s)?);
    let squared =
        (ox.sqr()? + oy.sqr()?)?.affine(1.0, LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR)?;
    squared
        .log()?
        .affine(0.5, 0.0)?
        .transpose(1, 2)?
        .reshape((b, s, grid.0, grid.1))
}

/// The largest attention weight of every query per mode on the token grid `(B, s, rows,
/// cols)`: 1 for attention on one key, `1 / N` for uniform attention.
pub fn peak_mass(combined: &Tensor, grid: (usize, usize)) -> Result<Tensor> {
    let (b, s, _, _) = combined.dims4()?;
    combined.max(3)?.reshape((b, s, grid.0, grid.1))
}

/// The [`StereoCue`](crate::decoder::head::StereoCue) of a block's combined attention: its
/// [`log_disparity`] (in `window`) and [`peak_mass`], present for every frame.
pub fn stereo_cue(
    combined: &Tensor,
    grid: (usize, usize),
    window: Option<usize>,
) -> Result<crate::decoder::head::StereoCue> {
    let b = combined.dim(0)?;
    Ok(crate::decoder::head::StereoCue {
        log_disparity: log_disparity(combined, grid, window)?,
        peak: peak_mass(combined, grid)?,
        present: Tensor::ones((b, 1, 1, 1), combined.dtype(), combined.device())?,
        in_image: None,
    })
}

/// The attention-weighted key offset of every query `(B, 1 + N, 2 s)`: per mode `sum_k a_ik
/// dx_ik`, then per mode `sum_k a_ik dy_ik` (patches), zero for the class token. With `window
/// = Some(r)` only the keys within `r` tokens (in x and y) of each query's attention peak count,
/// renormalised there (a windowed soft argmax: mass elsewhere no longer pulls the offset).
pub fn match_offsets(
    combined: &Tensor,
    grid: (usize, usize),
    window: Option<usize>,
) -> Result<Tensor> {
    let (b, s, n, _) = combined.dims4()?;
    let basis = chi_nn::gpca::relative_basis(grid, combined.device())?;
    let (dx, dy) = (
        basis.get(1)?.reshape((1, 1, n, n))?,
        basis.get(2)?.reshape((1, 1, n, n))?,
    );
    let weights = match window {
        None => combined.clone(),
        Some(r) => {
            let peak = combined.argmax_keepdim(3)?;
            let near = |d: &Tensor| -> Result<Tensor> {
                let d = d.broadcast_as((b, s, n, n))?.contiguous()?;
                let at_peak = d.gather(&peak, 3)?;
                d.broadcast_sub(&at_peak)?
                    .abs()?
                    .le(r as f64 + 0.5)?
                    .to_dtype(combined.dtype())
            };
            let kept = (combined * (near(&dx)? * near(&dy)?)?)?;
            kept.broadcast_div(&kept.sum_keepdim(3)?.affine(1.0, 1e-12)?)?
        }
    };
    let along = |d: &Tensor| weights.broadcast_mul(d)?.sum(3);
    let offsets = Tensor::cat(&[along(&dx)?, along(&dy)?], 1)?.transpose(1, 2)?;
    let cls = Tensor::zeros((b, 1, 2 * s), offsets.dtype(), combined.device())?;
    Tensor::cat(&[&cls, &offsets], 1)
}

/// One DCR block: `ca` (master), then `master_sa` and `reference_sa`. The cross-attention
/// reads the reference tokens as they enter the block, i.e. before this block's reference
/// SA layer.
#[derive(Debug, Clone)]
pub struct DcrBlock {
    /// The cross-attention; `None` in the monocular model (`ChiConfig::stereo = false`).
    pub ca: Option<CrossAttention>,
    /// SA layer of the master view.
    pub master_sa: SaBlock,
    /// SA layer of the reference view (the same weights as `master_sa` with shared towers).
    pub reference_sa: SaBlock,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn match_offsets_are_the_key_offsets_of_one_hot_attention_and_their_mean_otherwise() {
        // grid 2 x 3, two modes; query 4 = (row 1, col 1)
        let (grid, n) = ((2, 3), 6);
        let mut a = vec![0f32; 2 * n * n];
        a[4 * n + 0] = 1.0; // mode 0: key 0 = (0, 0): offset (-1, -1)
        a[n * n + 4 * n + 5] = 0.5; // mode 1: half on key 5 = (1, 2): (1, 0)
        a[n * n + 4 * n + 2] = 0.5; // and half on key 2 = (0, 2): (1, -1)
        let combined = Tensor::from_vec(a, (1, 2, n, n), &candle_core::Device::Cpu).unwrap();
        let off: Vec<Vec<Vec<f32>>> = match_offsets(&combined, grid, None)
            .unwrap()
            .to_vec3()
            .unwrap();
        assert_eq!(off[0].len(), 1 + n);
        assert_eq!(off[0][0], vec![0.0; 4], "the class token has no offset");
        // (dx mode 0, dx mode 1, dy mode 0, dy mode 1) of query 4 (row 1 + 4 after the class token)
        assert_eq!(off[0][5], vec![-1.0, 1.0, -1.0, -0.5]);
        // the same queries' log disparity: ln |(-1, -1)| and ln |(1, -0.5)|, softened
        let ld = log_disparity(&combined, grid, None).unwrap();
        assert_eq!(ld.dims(), [1, 2, 2, 3]);
        // [mode][query]
        let ld: Vec<Vec<f32>> = ld
            .squeeze(0)
            .unwrap()
            .flatten_from(1)
            .unwrap()
            .to_vec2()
            .unwrap();
        let e2 = LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR;
        let expect = [0.5 * (2.0 + e2).ln(), 0.5 * (1.25 + e2).ln()];
        for (mode, want) in expect.iter().enumerate() {
            assert!(
                (f64::from(ld[mode][4]) - want).abs() < 1e-6,
                "mode {mode}: {ld:?}"
            );
        }
        // query 0 has no attention at all: the floor
        assert!((f64::from(ld[0][0]) - LOG_DISPARITY_FLOOR.ln()).abs() < 1e-6);
    }

    #[test]
    fn a_peak_window_keeps_only_the_keys_near_each_querys_peak() {
        // grid 1 x 5, one mode; query 2 puts 0.5 on key 0 (offset -2), 0.3 on key 4 (+2)
        // and 0.2 on key 1 (-1): the full soft argmax says -0.6, the peak window of radius 1
        // around key 0 keeps keys 0 and 1: (0.5 * -2 + 0.2 * -1) / 0.7
        let (grid, n) = ((1, 5), 5);
        let mut a = vec![0f32; n * n];
        a[2 * n] = 0.5;
        a[2 * n + 4] = 0.3;
        a[2 * n + 1] = 0.2;
        let combined = Tensor::from_vec(a, (1, 1, n, n), &candle_core::Device::Cpu).unwrap();
        let full: Vec<Vec<Vec<f32>>> = match_offsets(&combined, grid, None)
            .unwrap()
            .to_vec3()
            .unwrap();
        let peak: Vec<Vec<Vec<f32>>> = match_offsets(&combined, grid, Some(1))
            .unwrap()
            .to_vec3()
            .unwrap();
        assert!((full[0][3][0] - -0.6).abs() < 1e-6, "{:?}", full[0][3]);
        assert!(
            (peak[0][3][0] - -1.2 / 0.7).abs() < 1e-6,
            "{:?}",
            peak[0][3]
        );
        assert_eq!(peak[0][3][1], 0.0, "no vertical offset");
    }
}
