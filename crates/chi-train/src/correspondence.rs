//! An optional correspondence loss on the cross-attention (issue 13's lever, off in the
//! paper rows): the renderer's exact matches say which reference token each master query
//! should attend to, and the loss is the cross-entropy of the combined attention (mean
//! over the polarized modes, every DCR block) at that token.

use candle_core::{DType, Device, Result, Tensor};
use chi_model::dcr_block::CaTrace;

use crate::data::{mask_flags, Batch};
use crate::focus::match_tokens;

/// One-hot targets `(batch, n, n)` with a 1 at every `(image, query, match key)` of
/// `matches`, and their number: what [`correspondence_loss`] takes.
pub fn onehot_targets(
    matches: impl IntoIterator<Item = (usize, usize, usize)>,
    batch: usize,
    n: usize,
    device: &Device,
) -> Result<(Tensor, usize)> {
    let mut onehot = vec![0f32; batch * n * n];
    let mut count = 0;
    for (k, query, key) in matches {
        onehot[(k * n + query) * n + key] = 1.0;
        count += 1;
    }
    Ok((Tensor::from_vec(onehot, (batch, n, n), device)?, count))
}

/// [`onehot_targets`] of the batch's ground-truth match tokens ([`match_tokens`], from the
/// master depth and the rig).
pub fn match_targets(batch: &Batch, patch: usize) -> Result<(Tensor, usize)> {
    let (b, _, h, w) = batch.gt_depth.dims4()?;
    let n = (h / patch) * (w / patch);
    let depth: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
    let valid = mask_flags(&batch.gt_valid)?;
    let matches = (0..b).flat_map(|k| {
        let range = k * h * w..(k + 1) * h * w;
        match_tokens(&batch.rig, patch, &depth[range.clone()], &valid[range])
            .into_iter()
            .enumerate()
            .filter_map(move |(i, m)| m.map(|j| (k, i, j)))
    });
    onehot_targets(matches, b, n, batch.gt_depth.device())
}

/// Mean over DCR blocks of `-log(attention at the match)` over the queries with a match; zero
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

    #[test]
    fn targets_are_the_disparity_shifted_tokens_of_a_fronto_parallel_wall() {
        // 64 x 16 pinhole, f = 32, B = 0.5 m, wall at 2 m: disparity 8 px = one 8 px token.
        let rig = StereoRig {
            camera: Camera::pinhole_hfov(64, 16, 90.0).unwrap(),
            baseline: 0.5,
        };
        let (h, w) = (16, 64);
        let dev = Device::Cpu;
        let batch = crate::data::Batch {
            master: Tensor::zeros((1, 3, h, w), DType::F32, &dev).unwrap(),
            reference: Tensor::zeros((1, 3, h, w), DType::F32, &dev).unwrap(),
            gt_depth: Tensor::full(2f32, (1, 1, h, w), &dev).unwrap(),
            gt_valid: Tensor::ones((1, 1, h, w), DType::F32, &dev).unwrap(),
            gt_foreground: None,
            rig,
            frames: vec![],
        };
        let (targets, count) = match_targets(&batch, 8).unwrap();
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
