//! An optional correspondence loss on the cross-attention (issue 13's lever, off in the
//! paper rows): the renderer's exact matches say which reference token each master query
//! should attend to, and the loss is the cross-entropy of the combined attention (mean
//! over the polarized modes, every DCR block) at that token.

use candle_core::{DType, Device, Result, Tensor};
use chi_model::dcr_block::CaTrace;

use crate::data::{mask_flags, Batch};
use crate::focus::{from_query_centre, match_positions, token_of};
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Which reference tokens a query's target names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchTargets {
    /// All weight on the token holding the match ([`match_tokens`]): the attention's expected
    /// offset can then only say the disparity to a whole token.
    #[default]
    Nearest,
    /// The match's position split bilinearly over the (up to) four token centres around it
    /// ([`bilinear_keys`]), so that the attention-weighted key offset at the optimum is the
    /// exact sub-token offset of the match.
    Bilinear,
}

/// Targets `(batch, n, n)` with `weight` at every `(image, query, key, weight)` of `matches`,
/// and the number of queries (the sum of the weights, each query's summing to 1): what
/// [`correspondence_loss`] takes.
pub fn soft_targets(
    matches: impl IntoIterator<Item = (usize, usize, usize, f32)>,
    batch: usize,
    n: usize,
    device: &Device,
) -> Result<(Tensor, usize)> {
    let mut targets = vec![0f32; batch * n * n];
    let mut total = 0f64;
    for (k, query, key, weight) in matches {
        targets[(k * n + query) * n + key] += weight;
        total += f64::from(weight);
    }
    Ok((
        Tensor::from_vec(targets, (batch, n, n), device)?,
        total.round() as usize,
    ))
}

/// The keys and weights of a match at `position` (token units, token `(c, r)` covering `[c, c +
/// 1) x [r, r + 1)`) on a `rows x cols` grid: bilinear weights of the token centres around it,
/// clamped to the grid at its border (a position outside the outer centres goes to the border
/// token). The weights sum to 1 and their mean key centre is `position` inside the centres.
pub fn bilinear_keys(position: DVec2, (rows, cols): (usize, usize)) -> Vec<(usize, f32)> {
    let split = |u: f64, len: usize| -> [(usize, f64); 2] {
        let u = (u - 0.5).clamp(0.0, (len - 1) as f64);
        let lo = (u.floor() as usize).min(len - 1);
        let f = u - lo as f64;
        [(lo, 1.0 - f), ((lo + 1).min(len - 1), f)]
    };
    let mut keys: Vec<(usize, f32)> = Vec::with_capacity(4);
    for (r, wr) in split(position.y, rows) {
        for (c, wc) in split(position.x, cols) {
            let (key, weight) = (r * cols + c, (wr * wc) as f32);
            if weight == 0.0 {
                continue;
            }
            match keys.iter_mut().find(|(k, _)| *k == key) {
                Some((_, w)) => *w += weight,
                None => keys.push((key, weight)),
            }
        }
    }
    keys
}

/// [`soft_targets`] of the batch's ground-truth matches ([`match_positions`], from the master
/// depth and the rig) in the `form` asked for. The bilinear targets place the match at its
/// offset from the query's centre pixel, so the keys' mean offset is the exact disparity.
pub fn match_targets(batch: &Batch, patch: usize, form: MatchTargets) -> Result<(Tensor, usize)> {
    let (b, _, h, w) = batch.gt_depth.dims4()?;
    let grid = (h / patch, w / patch);
    let n = grid.0 * grid.1;
    let depth: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
    let valid = mask_flags(&batch.gt_valid)?;
    let mut matches = Vec::new();
    for k in 0..b {
        let range = k * h * w..(k + 1) * h * w;
        let positions = match_positions(&batch.rig, patch, &depth[range.clone()], &valid[range]);
        for (query, position) in positions.into_iter().enumerate() {
            let Some(position) = position else { continue };
            match form {
                MatchTargets::Nearest => matches.push((k, query, token_of(position, grid.1), 1.0)),
                // so that a zero offset names the query's own token
                MatchTargets::Bilinear => matches.extend(
                    bilinear_keys(from_query_centre(position, patch), grid)
                        .into_iter()
                        .map(|(key, weight)| (k, query, key, weight)),
                ),
            }
        }
    }
    soft_targets(matches, b, n, batch.gt_depth.device())
}

/// Mean over DCR blocks of the cross-entropy `-sum_k t_k log(attention at k)` of the targets over
/// the queries with a match (`-log(attention at the match)` for one-hot targets); zero
/// when there is no trace (monocular model) or no match.
pub fn correspondence_loss(traces: &[CaTrace], targets: &Tensor, count: usize) -> Result<Tensor> {
    let device: &Device = targets.device();
    if traces.is_empty() || count == 0 {
        return Tensor::zeros((), DType::F32, device);
    }
    let mut sum = Tensor::zeros((), DType::F32, device)?;
    for trace in traces {
        let attention = trace.combined.mean(1)?;
        let at_match = (attention.affine(1.0, 1e-6)?.log()? * targets)?.sum_all()?;
        sum = (sum - at_match)?;
    }
    sum.affine(1.0 / (count * traces.len()) as f64, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::{Camera, StereoRig};

    fn trace(combined: Tensor) -> CaTrace {
        let (b, _, n, _) = combined.dims4().unwrap();
        let zeros = Tensor::zeros((b, n), DType::F32, &Device::Cpu).unwrap();
        CaTrace {
            content: combined.clone(),
            positional: None,
            entropy: zeros.clone().unsqueeze(1).unwrap(),
            heat: zeros,
            combined,
        }
    }

    #[test]
    fn the_loss_is_minus_log_of_the_attention_at_the_match_averaged_by_hand() {
        // One image, 2 queries x 2 keys, 2 modes; query 0 matches key 1, query 1 has no match.
        let combined = Tensor::from_vec(
            vec![0.2f32, 0.8, 0.5, 0.5, 0.4, 0.6, 0.9, 0.1],
            (1, 2, 2, 2),
            &Device::Cpu,
        )
        .unwrap();
        let targets = Tensor::from_vec(vec![0f32, 1.0, 0.0, 0.0], (1, 2, 2), &Device::Cpu).unwrap();
        let loss = correspondence_loss(&[trace(combined)], &targets, 1)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        // mean over modes at (query 0, key 1): (0.8 + 0.6) / 2 = 0.7
        assert!((loss - -(0.7f32 + 1e-6).ln()).abs() < 1e-6, "{loss}");
    }

    /// One frame of a 64 x 16 pinhole rig (f = 32 px, B = 0.5 m) facing a wall at `z` metres:
    /// disparity 16 / z px.
    fn wall(z: f32) -> crate::data::Batch {
        let rig = StereoRig::new(Camera::pinhole_hfov(64, 16, 90.0).unwrap(), 0.5);
        let (h, w) = (16, 64);
        let dev = Device::Cpu;
        crate::data::Batch {
            master: Tensor::zeros((1, 3, h, w), DType::F32, &dev).unwrap(),
            reference: Tensor::zeros((1, 3, h, w), DType::F32, &dev).unwrap(),
            gt_depth: Tensor::full(z, (1, 1, h, w), &dev).unwrap(),
            gt_valid: Tensor::ones((1, 1, h, w), DType::F32, &dev).unwrap(),
            gt_foreground: None,
            rig,
            frames: vec![],
            context: None,
        }
    }

    #[test]
    fn bilinear_keys_sum_to_one_and_centre_on_the_position_inside_the_grid() {
        let (rows, cols) = (3, 5);
        for &(x, y) in &[(2.3, 1.7), (0.5, 0.5), (4.49, 2.5), (1.0, 2.0)] {
            let keys = bilinear_keys(DVec2::new(x, y), (rows, cols));
            let total: f32 = keys.iter().map(|k| k.1).sum();
            assert!((total - 1.0).abs() < 1e-6, "({x}, {y}): {keys:?}");
            let mean = keys.iter().fold(DVec2::ZERO, |m, &(k, w)| {
                let centre = DVec2::new((k % cols) as f64 + 0.5, (k / cols) as f64 + 0.5);
                m + centre * w as f64
            });
            assert!(
                (mean - DVec2::new(x, y)).length() < 1e-6,
                "({x}, {y}): {mean}"
            );
        }
        // outside the outer centres: all on the border token
        assert_eq!(
            bilinear_keys(DVec2::new(0.1, 2.9), (rows, cols)),
            vec![(10, 1.0)]
        );
    }

    #[test]
    fn bilinear_targets_split_a_one_and_a_half_token_disparity_over_the_two_tokens() {
        // wall at 4/3 m: disparity 12 px = 1.5 tokens of 8 px, so half on each neighbour
        let (targets, count) = match_targets(&wall(4.0 / 3.0), 8, MatchTargets::Bilinear).unwrap();
        let t: Vec<Vec<Vec<f32>>> = targets.to_vec3().unwrap();
        // column 0's matches fall off the reference image; column 1's land on pixel 0, outside
        // the outer token centres, so wholly on token 0
        assert_eq!(count, 2 * 7);
        for r in 0..2 {
            assert_eq!(t[0][r * 8 + 1][r * 8], 1.0);
            for c in 2..8 {
                let q = r * 8 + c;
                assert!((t[0][q][q - 1] - 0.5).abs() < 1e-6, "query ({r}, {c})");
                assert!((t[0][q][q - 2] - 0.5).abs() < 1e-6, "query ({r}, {c})");
                assert!((t[0][q].iter().sum::<f32>() - 1.0).abs() < 1e-6);
            }
        }
        // and a zero disparity (a wall at infinity, far beyond the grid) is the own token
        let (far, _) = match_targets(&wall(1e6), 8, MatchTargets::Bilinear).unwrap();
        let far: Vec<Vec<Vec<f32>>> = far.to_vec3().unwrap();
        assert!((far[0][3][3] - 1.0).abs() < 1e-4, "{:?}", far[0][3]);
    }

    #[test]
    fn targets_are_the_disparity_shifted_tokens_of_a_fronto_parallel_wall() {
        // wall at 2 m: disparity 8 px = one 8 px token.
        let (targets, count) = match_targets(&wall(2.0), 8, MatchTargets::Nearest).unwrap();
        let t: Vec<Vec<Vec<f32>>> = targets.to_vec3().unwrap();
        // 2 x 8 tokens; the leftmost column's matches fall off the reference image.
        assert_eq!(count, 2 * 7);
        for r in 0..2 {
            assert_eq!(t[0][r * 8].iter().sum::<f32>(), 0.0);
            for c in 1..8 {
                assert_eq!(t[0][r * 8 + c][r * 8 + c - 1], 1.0, "query ({r}, {c})");
            }
        }
    }
}
