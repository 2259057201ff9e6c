//! Attention focus against texture: the paper's Figure 4 says that queries in textured areas
//! attend to few reference tokens (focused, low entropy) and queries in texture-less areas
//! spread their attention (dispersed, high entropy). [`attention_focus`] measures that over
//! whole frames: per DCR block, the entropy of every query's combined attention (mean over
//! modes, divided by `ln N` so 1 is uniform over the `N` tokens) against its patch's
//! texture (standard deviation of the master luminance inside the patch), summarised by
//! Spearman's rank correlation and the mean entropy of the most and least textured quarter.
//! Fisheye queries whose patch centre lies outside the image circle are left out.

use candle_core::Device;
use chi_model::{ChiTransformer, ForwardOptions, Queries};
use indicatif::ProgressBar;
use serde::Serialize;

use crate::data::StereoData;
use crate::infer::{check_data_size, key_mask, InferError};

/// Entropy and texture of one query token.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TokenFocus {
    /// Standard deviation of the luminance (Rec. 709 weights, in [0, 1]) inside the patch.
    pub texture: f32,
    /// Entropy of the combined attention over the reference tokens, divided by `ln N`.
    pub entropy: f32,
}

/// The summary of one DCR block over all frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BlockFocus {
    /// DCR block index.
    pub block: usize,
    /// Query tokens measured (all frames).
    pub tokens: usize,
    /// Spearman's rank correlation of texture and entropy (negative: textured is focused).
    pub spearman: f64,
    /// Mean normalised entropy of the most textured quarter of the tokens.
    pub entropy_textured: f64,
    /// Mean normalised entropy of the least textured quarter of the tokens.
    pub entropy_textureless: f64,
    /// Mean normalised entropy of all tokens.
    pub entropy_mean: f64,
}

/// Spearman's rank correlation of two equally long samples (ties get their mean rank);
/// `NaN` when either sample is constant or shorter than 2.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let mean = (n + 1.0) / 2.0;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - mean) * (y - mean);
        saa += (x - mean) * (x - mean);
        sbb += (y - mean) * (y - mean);
    }
    sab / (saa * sbb).sqrt()
}

/// 1-based ranks of `v`, ties sharing their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
    let mut rank = vec![0.0; v.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && v[order[end]] == v[order[start]] {
            end += 1;
        }
        let shared = (start + end + 1) as f64 / 2.0;
        for &i in &order[start..end] {
            rank[i] = shared;
        }
        start = end;
    }
    rank
}

/// Summarises the tokens of one block (see [`BlockFocus`]).
pub fn summarise(block: usize, tokens: &[TokenFocus]) -> BlockFocus {
    let texture: Vec<f64> = tokens.iter().map(|t| t.texture as f64).collect();
    let entropy: Vec<f64> = tokens.iter().map(|t| t.entropy as f64).collect();
    let mut by_texture: Vec<&TokenFocus> = tokens.iter().collect();
    by_texture.sort_by(|a, b| a.texture.total_cmp(&b.texture));
    let quarter = (tokens.len() / 4).max(1).min(tokens.len());
    let mean =
        |ts: &[&TokenFocus]| ts.iter().map(|t| t.entropy as f64).sum::<f64>() / ts.len() as f64;
    BlockFocus {
        block,
        tokens: tokens.len(),
        spearman: spearman(&texture, &entropy),
        entropy_textured: mean(&by_texture[tokens.len() - quarter..]),
        entropy_textureless: mean(&by_texture[..quarter]),
        entropy_mean: entropy.iter().sum::<f64>() / entropy.len() as f64,
    }
}

/// Luminance standard deviation of every `patch x patch` cell of a `(3, H, W)` image in
/// [0, 1] (row-major over the token grid).
pub fn patch_texture(image: &[f32], (h, w): (usize, usize), patch: usize) -> Vec<f32> {
    let (rows, cols) = (h / patch, w / patch);
    let luma = |y: usize, x: usize| {
        0.2126 * image[y * w + x]
            + 0.7152 * image[h * w + y * w + x]
            + 0.0722 * image[2 * h * w + y * w + x]
    };
    let mut out = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let (mut s, mut s2) = (0f64, 0f64);
            for y in r * patch..(r + 1) * patch {
                for x in c * patch..(c + 1) * patch {
                    let l = luma(y, x) as f64;
                    s += l;
                    s2 += l * l;
                }
            }
            let n = (patch * patch) as f64;
            out.push(((s2 / n - (s / n).powi(2)).max(0.0)).sqrt() as f32);
        }
    }
    out
}

/// Measures the first `frames` frames of `data` (all when larger) and returns one summary
/// per DCR block (none for a monocular model) with every token's measurement. Advances
/// `progress` per frame.
pub fn attention_focus(
    model: &ChiTransformer,
    data: &StereoData,
    frames: usize,
    device: &Device,
    progress: &ProgressBar,
) -> Result<Vec<(BlockFocus, Vec<TokenFocus>)>, InferError> {
    check_data_size(model, data)?;
    let rig = *data.rig();
    let patch = model.config().patch_size();
    let (h, w) = (rig.camera.height as usize, rig.camera.width as usize);
    let mask = key_mask(model, &rig, 1, device)?;
    let valid: Option<Vec<f32>> = mask
        .as_ref()
        .map(|m| m.flatten_all()?.to_vec1())
        .transpose()?;
    // ln of the number of valid keys: the entropy of uniform attention.
    let keys = valid
        .as_ref()
        .map_or(((h / patch) * (w / patch)) as f32, |v| v.iter().sum());
    let norm = keys.max(2.0).ln();
    let mut tokens: Vec<Vec<TokenFocus>> = Vec::new();
    let opts = ForwardOptions {
        key_valid: mask.as_ref(),
        both_views: false,
    };
    let frames = frames.min(data.len());
    progress.set_length(frames as u64);
    for i in 0..frames {
        let batch = data.eval_batch(i, 1, device)?;
        let (_, intro) = model.introspect(&batch.master, &batch.reference, &opts, &Queries::All)?;
        let image: Vec<f32> = batch.master.flatten_all()?.to_vec1()?;
        let texture = patch_texture(&image, (h, w), patch);
        tokens.resize(intro.blocks.len(), Vec::new());
        for (block, out) in intro.blocks.iter().zip(tokens.iter_mut()) {
            // (1, s, Q) -> mean over modes -> (Q,)
            let entropy: Vec<f32> = block.entropy.mean(1)?.flatten_all()?.to_vec1()?;
            for (q, (&e, &t)) in entropy.iter().zip(&texture).enumerate() {
                if valid.as_ref().is_none_or(|v| v[q] > 0.5) {
                    out.push(TokenFocus {
                        texture: t,
                        entropy: e / norm,
                    });
                }
            }
        }
        progress.inc(1);
    }
    Ok(tokens
        .into_iter()
        .enumerate()
        .map(|(b, t)| (summarise(b, &t), t))
        .collect())
}

/// The markdown table of [`attention_focus`]'s summaries.
pub fn to_markdown(blocks: &[BlockFocus]) -> String {
    let mut s = String::from(
        "| DCR block | tokens | Spearman(texture, entropy) | entropy, most textured 25 % | entropy, least textured 25 % | mean entropy |\n|---|---|---|---|---|---|\n",
    );
    for b in blocks {
        s += &format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            b.block,
            b.tokens,
            b.spearman,
            b.entropy_textured,
            b.entropy_textureless,
            b.entropy_mean
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_of_hand_computed_samples() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!((spearman(&a, &[2.0, 4.0, 6.0, 8.0, 100.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[5.0, 4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // d = rank differences (0, 0, 1, -1, 0): rho = 1 - 6 * 2 / (5 * 24) = 0.9
        assert!((spearman(&a, &[1.0, 2.0, 4.0, 3.0, 5.0]) - 0.9).abs() < 1e-12);
        // Ties share their mean rank: ranks of (1, 1, 2) are (1.5, 1.5, 3).
        assert_eq!(ranks(&[1.0, 1.0, 2.0]), vec![1.5, 1.5, 3.0]);
        assert!(spearman(&a, &[1.0; 5]).is_nan());
    }

    #[test]
    fn patch_texture_is_the_luminance_deviation_of_each_cell() {
        // 2x4 grey image, two 2x2 patches: a constant one and a checkerboard of 0 and 1.
        let (h, w) = (2, 4);
        let grey = [0.5, 0.5, 0.0, 1.0, 0.5, 0.5, 1.0, 0.0];
        let image: Vec<f32> = grey.iter().cycle().take(3 * h * w).copied().collect();
        let t = patch_texture(&image, (h, w), 2);
        assert!(t[0].abs() < 1e-6, "{t:?}");
        assert!((t[1] - 0.5).abs() < 1e-5, "{t:?}");
    }

    #[test]
    fn summary_splits_tokens_by_texture() {
        let tokens: Vec<TokenFocus> = (0..8)
            .map(|i| TokenFocus {
                texture: i as f32,
                entropy: 1.0 - i as f32 / 10.0,
            })
            .collect();
        let s = summarise(0, &tokens);
        assert!((s.spearman + 1.0).abs() < 1e-12);
        assert!((s.entropy_textured - 0.35).abs() < 1e-6, "{s:?}");
        assert!((s.entropy_textureless - 0.95).abs() < 1e-6, "{s:?}");
        assert_eq!(s.tokens, 8);
    }
}
