//! A stride-4 correlation readout of inverse depth along the rig's epipolar curves (a plane
//! sweep cost volume on the stem features, as in DispNetC or MVS networks), the depth head's
//! stereo cue with [`ChiConfig::correlation`] in place of the attention's (not in the paper).
//!
//! The master's and the reference's stride-4 stem features go through one shared 3x3 conv
//! (`correlation.proj`, `channels` outputs). For every step `k` in `0..levels` a
//! [`SweepGrid`] gives, per master cell, where the point of inverse depth `k * step / (f B)`
//! on its ray lands in the reference feature map (from the rig: `chi_geometry::StereoRig::
//! reference_pixel`, so pinhole, turned and fisheye rigs alike; a rectified pinhole rig gives
//! `x - step k` px; the default step, 4 px, is one cell). The cost is `<f_m, bilinear f_r at that point> /
//! sqrt(channels)`, steps that leave the reference image are masked, a softmax over the steps
//! gives each cell a distribution and its mean step is the cue's disparity (a soft argmin:
//! sub-step precision, a gradient to the features from the first step); its peak is the
//! largest step weight. With [`CorrelationConfig::aggregate`] residual 3x3 convolutions over
//! the volume (steps as channels) smooth and reshape the cost before the softmax, so a cell of
//! a texture-poor wall can take its neighbours' evidence (cost aggregation, as in classical
//! and learned stereo). With [`CorrelationConfig::cosine`] the cost is the cosine of the two
//! projected features times a learned scale instead of their dot product.

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::config::{ChiConfig, CorrelationConfig};
use crate::dcr_block::LOG_DISPARITY_FLOOR;
use crate::decoder::head::StereoCue;
use chi_nn::conv::Conv;

/// Stride of the stem features the correlation compares (the stem's first tap).
pub const CORRELATION_STRIDE: usize = 4;

/// The cosine cost's starting scale (`correlation.scale`): a temperature of 0.1, as in
/// contrastive feature matching, so cosines of -1 to 1 span logits of -10 to 10.
pub const COSINE_SCALE_INIT: f64 = 10.0;

/// Added to a feature's squared length before its unit scaling (a zero feature stays zero).
const COSINE_EPS: f64 = 1e-6;

/// The bias of a step that leaves the reference image (a softmax weight of ~0).
const OUTSIDE: f32 = -1e4;

/// Where each master cell's steps land in the reference stride-4 feature map.
#[derive(Debug, Clone)]
pub struct SweepGrid {
    /// Column and row, in cells (cell `j`'s centre is pixel `4 j`: the stem's two stride-2,
    /// pad-1 convolutions centre their outputs there), `(B, 1, levels h, w)`.
    pub x: Tensor,
    /// See `x`.
    pub y: Tensor,
    /// 0 where the step lands within the span of the reference map's cell centres, a large
    /// negative number where not (or where the master cell has no ray), `(B, levels, h, w)`.
    pub bias: Tensor,
}

impl SweepGrid {
    /// From `positions[(k h + i) w + j]`: the reference pixel (continuous, pixel-centre
    /// convention) of step `k` of master cell `(i, j)`, `None` where it has none; repeated over
    /// a batch of `batch`.
    pub fn from_pixels(
        positions: &[Option<(f64, f64)>],
        levels: usize,
        (h, w): (usize, usize),
        batch: usize,
        device: &candle_core::Device,
    ) -> Result<Self> {
        if positions.len() != levels * h * w {
            candle_core::bail!(
                "sweep grid: {} positions for {levels} steps of {h}x{w} cells",
                positions.len()
            );
        }
        let s = CORRELATION_STRIDE as f64;
        let cell = |p: f64| p / s;
        // inside the span of the map's cell centres, up to rounding (a rectified rig's step 0
        // can land at -1e-15), clamped onto it
        let (xmax, ymax) = ((w - 1) as f64, (h - 1) as f64);
        let inside = |v: f64, max: f64| (-1e-6..=max + 1e-6).contains(&v);
        let cells: Vec<Option<(f64, f64)>> = positions
            .iter()
            .map(|p| {
                p.map(|(x, y)| (cell(x), cell(y)))
                    .filter(|&(x, y)| inside(x, xmax) && inside(y, ymax))
                    .map(|(x, y)| (x.clamp(0.0, xmax), y.clamp(0.0, ymax)))
            })
            .collect();
        let coord = |pick: fn((f64, f64)) -> f64| {
            let v: Vec<f32> = cells.iter().map(|c| c.map_or(0.0, pick) as f32).collect();
            Tensor::from_vec(v, (1, 1, levels * h, w), device)?.repeat((batch, 1, 1, 1))
        };
        let bias: Vec<f32> = cells
            .iter()
            .map(|c| if c.is_some() { 0.0 } else { OUTSIDE })
            .collect();
        Ok(Self {
            x: coord(|c| c.0)?,
            y: coord(|c| c.1)?,
            bias: Tensor::from_vec(bias, (1, levels, h, w), device)?.repeat((batch, 1, 1, 1))?,
        })
    }

    /// 1 where a step lands inside the reference image, 0 where not, `(B, levels, h, w)`.
    pub fn inside(&self) -> Result<Tensor> {
        self.bias.ge(OUTSIDE as f64 / 2.0)?.to_dtype(DType::F32)
    }
}

/// One residual block of cost aggregation: `cost + b(relu(a(cost)))`, 3x3 convolutions over
/// the cell grid with the sweep steps as channels (`b` starts at zero, so a fresh block passes
/// the raw cost through).
#[derive(Debug, Clone)]
struct AggregationBlock {
    a: Conv,
    b: Conv,
}

impl AggregationBlock {
    fn new(levels: usize, vb: VarBuilder) -> Result<Self> {
        let zero = candle_nn::Init::Const(0.0);
        Ok(Self {
            a: Conv::new(levels, levels, 3, 1, true, vb.pp("a"))?,
            b: Conv::with_inits(levels, levels, 3, 1, zero, Some(zero), vb.pp("b"))?,
        })
    }
}

impl Module for AggregationBlock {
    fn forward(&self, cost: &Tensor) -> Result<Tensor> {
        cost + self.b.forward(&self.a.forward(cost)?.relu()?)?
    }
}

/// The correlation readout (parameters `correlation.proj.{weight,bias}`,
/// `correlation.aggregate.{i}.{a,b}.{weight,bias}` with [`CorrelationConfig::aggregate`], and
/// `correlation.scale` with [`CorrelationConfig::cosine`]).
#[derive(Debug, Clone)]
pub struct Correlation {
    proj: Conv,
    /// The cosine cost's learned scale, `(1,)`; absent: the raw cost over `sqrt(channels)`.
    cosine_scale: Option<Tensor>,
    aggregate: Vec<AggregationBlock>,
    levels: usize,
    channels: usize,
    step: usize,
    patch: usize,
}

impl Correlation {
    /// Builds the shared projection of the stride-4 stem tap.
    pub fn new(cfg: &ChiConfig, corr: &CorrelationConfig, vb: VarBuilder) -> Result<Self> {
        let c_in = cfg.embed.tap_channels()[0];
        Ok(Self {
            proj: Conv::new(c_in, corr.channels, 3, 1, true, vb.pp("proj"))?,
            cosine_scale: corr
                .cosine
                .then(|| vb.get_with_hints(1, "scale", candle_nn::Init::Const(COSINE_SCALE_INIT)))
                .transpose()?,
            aggregate: (0..corr.aggregate)
                .map(|i| AggregationBlock::new(corr.levels, vb.pp("aggregate").pp(i)))
                .collect::<Result<_>>()?,
            levels: corr.levels,
            channels: corr.channels,
            step: corr.step,
            patch: cfg.patch_size(),
        })
    }

    /// The step weights `(B, levels, h, w)` of master cells against the reference, from the
    /// stride-4 taps of both views stacked `(2B, C, h, w)` (masters first) and the rig's sweep.
    pub fn weights(&self, taps: &Tensor, sweep: &SweepGrid) -> Result<Tensor> {
        let mut feats = self.proj.forward(taps)?;
        if self.cosine_scale.is_some() {
            let length = feats
                .sqr()?
                .sum_keepdim(1)?
                .affine(1.0, COSINE_EPS)?
                .sqrt()?;
            feats = feats.broadcast_div(&length)?;
        }
        let (b2, k, h, w) = feats.dims4()?;
        let b = b2 / 2;
        let (fm, fr) = (feats.narrow(0, 0, b)?, feats.narrow(0, b, b)?);
        if sweep.bias.dims() != [b, self.levels, h, w] {
            candle_core::bail!(
                "correlation: sweep grid {:?} for {b} frames of {h}x{w} cells and {} steps",
                sweep.bias.dims(),
                self.levels
            );
        }
        let sampled = chi_nn::grid_sample::bilinear_samples(&fr, &sweep.x, &sweep.y)?;
        let sampled = sampled.reshape((b, k, self.levels, h, w))?;
        let dot = sampled.broadcast_mul(&fm.unsqueeze(2)?)?.sum(1)?;
        let mut cost = match &self.cosine_scale {
            Some(scale) => dot.broadcast_mul(scale)?,
            None => dot.affine(1.0 / (self.channels as f64).sqrt(), 0.0)?,
        };
        if !self.aggregate.is_empty() {
            // steps outside the reference image sampled no features: they enter the first
            // block as zero cost, not as the clamped border's; later blocks read what the block
            // before wrote there (the softmax ignores those steps either way)
            cost = (cost * sweep.inside()?)?;
            for block in &self.aggregate {
                cost = block.forward(&cost)?;
            }
        }
        candle_nn::ops::softmax(&(cost + &sweep.bias)?, 1)
    }

    /// The [`StereoCue`] of one mode from the step weights `p` ([`Self::weights`]): `ln` of
    /// the mean step in patches (softened like the attention's, [`LOG_DISPARITY_FLOOR`]; a
    /// rectified pinhole rig's disparity) and the peak step weight, at stride 4.
    pub fn cue(&self, p: &Tensor, sweep: &SweepGrid) -> Result<StereoCue> {
        let levels = p.dim(1)?;
        let steps: Vec<f32> = (0..levels)
            .map(|d| (d * self.step) as f32 / self.patch as f32)
            .collect();
        let steps = Tensor::from_vec(steps, (1, levels, 1, 1), p.device())?;
        let disparity = p.broadcast_mul(&steps)?.sum_keepdim(1)?;
        let log_disparity = disparity
            .sqr()?
            .affine(1.0, LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR)?
            .log()?
            .affine(0.5, 0.0)?;
        // a cell none of whose steps lands in the reference image (a turned rig's border
        // columns) has no stereo: its cue is absent there
        let inside = sweep.inside()?;
        Ok(StereoCue {
            log_disparity,
            peak: p.max_keepdim(1)?,
            present: inside.max_keepdim(1)?,
            in_image: Some(inside.mean_keepdim(1)?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::VarMap;

    /// A correlation on a micro config whose projection is the identity (centre tap 1), with
    /// `aggregate` fresh aggregation blocks and the raw or the cosine cost, and its variables.
    fn identity_correlation(
        levels: usize,
        step: usize,
        aggregate: usize,
        cosine: bool,
    ) -> (Correlation, usize, VarMap) {
        let cfg = crate::presets::micro();
        let c = cfg.embed.tap_channels()[0];
        let corr = CorrelationConfig {
            levels,
            channels: c,
            step,
            aggregate,
            in_image_share: false,
            cosine,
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
        drop(data);
        (model, c, varmap)
    }

    /// Stacked taps `(2, c, h, w)` of sharp pseudo-random master features (a fixed LCG: a
    /// match scores far above every other position) and a reference shifted by two cells:
    /// master cell x matches reference cell x - 2.
    fn two_cells_apart(c: usize, (h, w): (usize, usize)) -> Tensor {
        let mut state = 12345u32;
        let values: Vec<f32> = (0..c * h * w)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                ((state >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * 40.0
            })
            .collect();
        let master = Tensor::from_vec(values, (1, c, h, w), &Device::Cpu).unwrap();
        let reference = Tensor::cat(
            &[
                &master.narrow(3, 2, w - 2).unwrap(),
                &Tensor::zeros((1, c, h, 2), DType::F32, &Device::Cpu).unwrap(),
            ],
            3,
        )
        .unwrap();
        Tensor::cat(&[&master, &reference], 0).unwrap()
    }

    /// A rectified rig's sweep of `levels` steps of `step` px on `h x w` cells.
    fn row_sweep(levels: usize, step: f64, (h, w): (usize, usize)) -> SweepGrid {
        let mut positions = Vec::new();
        for k in 0..levels {
            for i in 0..h {
                for j in 0..w {
                    let px = |c: usize| 4.0 * c as f64;
                    positions.push(Some((px(j) - step * k as f64, px(i))));
                }
            }
        }
        SweepGrid::from_pixels(&positions, levels, (h, w), 1, &Device::Cpu).unwrap()
    }

    /// One frame's one-channel map as rows.
    fn rows(t: &Tensor) -> Vec<Vec<f32>> {
        t.squeeze(0).unwrap().squeeze(0).unwrap().to_vec2().unwrap()
    }

    #[test]
    fn a_reference_shifted_by_two_steps_reads_as_eight_pixels_and_cannot_look_outside_it() {
        let (corr, c, _) = identity_correlation(6, 4, 0, false);
        let (h, w) = (3, 16);
        let taps = two_cells_apart(c, (h, w));
        // a rectified rig's sweep: step k of cell j is cell j - k (pixel 4 (j - k))
        let sweep = row_sweep(6, 4.0, (h, w));
        let p = corr.weights(&taps, &sweep).unwrap();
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
        let cue = corr.cue(&p, &sweep).unwrap();
        let ld = rows(&cue.log_disparity);
        let expected = 0.5 * (1.0f32 + (LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR) as f32).ln();
        assert_eq!(corr.patch, 8);
        for row in &ld {
            for &v in &row[4..w - 2] {
                assert!((v - expected).abs() < 1e-2, "{v} {expected}");
            }
        }
        // the match's step holds nearly all the weight; the first two columns have no match
        for row in &rows(&cue.peak) {
            assert!(row[4..w - 2].iter().all(|&v| v > 0.99), "{row:?}");
        }
        // every cell has a step inside the image (step 0), so the cue is present everywhere
        let present: Vec<f32> = cue.present.flatten_all().unwrap().to_vec1().unwrap();
        assert!(present.iter().all(|&v| v == 1.0));
        // the in-image share: cell x keeps steps 0..=x of the 6 (all from x = 5 on)
        for row in &rows(cue.in_image.as_ref().unwrap()) {
            for (x, &v) in row.iter().enumerate() {
                let expected = (x + 1).min(6) as f32 / 6.0;
                assert!((v - expected).abs() < 1e-6, "x {x}: {v} {expected}");
            }
        }
    }

    #[test]
    fn half_cell_steps_read_the_same_eight_pixels_at_twice_the_step_count() {
        // 2 px steps: the 8 px match is step 4 (odd steps sample between cells)
        let (corr, c, _) = identity_correlation(8, 2, 0, false);
        let (h, w) = (3, 16);
        let sweep = row_sweep(8, 2.0, (h, w));
        let p = corr.weights(&two_cells_apart(c, (h, w)), &sweep).unwrap();
        let cue = corr.cue(&p, &sweep).unwrap();
        let expected = 0.5 * (1.0f32 + (LOG_DISPARITY_FLOOR * LOG_DISPARITY_FLOOR) as f32).ln();
        for (row, peak) in rows(&cue.log_disparity).iter().zip(rows(&cue.peak)) {
            for x in 4..w - 2 {
                assert!(
                    (row[x] - expected).abs() < 1e-2,
                    "x {x}: {} for {expected}",
                    row[x]
                );
                assert!(peak[x] > 0.99, "x {x}: peak {}", peak[x]);
            }
        }
    }

    #[test]
    fn aggregation_starts_as_the_raw_cost_and_filters_the_masked_volume_by_step() {
        let (h, w) = (3, 10);
        let levels = 4;
        // soft features, so that the softmax is not one-hot and the filter shows
        let (raw, c, _) = identity_correlation(levels, 4, 0, false);
        let taps = two_cells_apart(c, (h, w)).affine(1.0 / 40.0, 0.0).unwrap();
        let sweep = row_sweep(levels, 4.0, (h, w));
        let p_raw = raw.weights(&taps, &sweep).unwrap();
        let (aggregated, _, varmap) = identity_correlation(levels, 4, 1, false);
        let fresh = aggregated.weights(&taps, &sweep).unwrap();
        let gap = (&fresh - &p_raw).unwrap().abs().unwrap().max_all().unwrap();
        assert!(
            gap.to_scalar::<f32>().unwrap() < 1e-6,
            "a fresh block changed the weights"
        );

        // a: a 3x3 mean of each step's own plane; b: the identity. The block's cost is
        // c + relu(mean3x3(c)), c zero where a step leaves the image.
        let kernel = |tap: &dyn Fn(usize, usize) -> f32| {
            let mut k = vec![0f32; levels * levels * 9];
            for l in 0..levels {
                for t in 0..9 {
                    k[(l * levels + l) * 9 + t] = tap(l, t);
                }
            }
            Tensor::from_vec(k, (levels, levels, 3, 3), &Device::Cpu).unwrap()
        };
        {
            let data = varmap.data().lock().unwrap();
            let set = |name: &str, t: Tensor| data[name].set(&t).unwrap();
            set(
                "correlation.aggregate.0.a.weight",
                kernel(&|_, _| 1.0 / 9.0),
            );
            set(
                "correlation.aggregate.0.b.weight",
                kernel(&|_, t| f32::from(t == 4)),
            );
            let zero = Tensor::zeros(levels, DType::F32, &Device::Cpu).unwrap();
            set("correlation.aggregate.0.a.bias", zero);
        }
        let p = aggregated.weights(&taps, &sweep).unwrap();
        let p: Vec<Vec<Vec<f32>>> = p.squeeze(0).unwrap().to_vec3().unwrap();

        // the same by hand: the cost of step k at cell (i, j) is master (i, j) against
        // reference (i, j - k), a dot product over sqrt(c)
        let t: Vec<Vec<Vec<Vec<f32>>>> = (0..2)
            .map(|v| taps.get(v).unwrap().to_vec3().unwrap())
            .collect();
        let cost = |k: usize, i: isize, j: isize| -> f32 {
            if i < 0 || j < 0 || i >= h as isize || j >= w as isize || (j as usize) < k {
                return 0.0;
            }
            let (i, j) = (i as usize, j as usize);
            (0..c)
                .map(|ch| t[0][ch][i][j] * t[1][ch][i][j - k])
                .sum::<f32>()
                / (c as f32).sqrt()
        };
        for i in 0..h {
            for j in 0..w {
                let logits: Vec<f32> = (0..levels)
                    .map(|k| {
                        let (ii, jj) = (i as isize, j as isize);
                        let mean: f32 = (-1..=1)
                            .flat_map(|di| (-1..=1).map(move |dj| (di, dj)))
                            .map(|(di, dj)| cost(k, ii + di, jj + dj))
                            .sum::<f32>()
                            / 9.0;
                        let masked = if j < k { OUTSIDE } else { 0.0 };
                        cost(k, ii, jj) + mean.max(0.0) + masked
                    })
                    .collect();
                let top = logits.iter().cloned().fold(f32::MIN, f32::max);
                let z: f32 = logits.iter().map(|l| (l - top).exp()).sum();
                for k in 0..levels {
                    let want = (logits[k] - top).exp() / z;
                    assert!(
                        (p[k][i][j] - want).abs() < 1e-5,
                        "step {k} cell ({i}, {j}): {} against {want}",
                        p[k][i][j]
                    );
                }
            }
        }
        let moved =
            (p_raw.squeeze(0).unwrap().to_vec3::<f32>().unwrap()[0][1][5] - p[0][1][5]).abs();
        assert!(moved > 1e-3, "the filter changed nothing: {moved}");
    }

    #[test]
    fn the_cosine_cost_is_the_scaled_cosine_and_stays_sharp_when_the_projection_shrinks() {
        let (h, w, levels) = (3, 16, 6);
        let sweep = row_sweep(levels, 4.0, (h, w));
        let weights_at = |cosine: bool, shrink: f64| {
            let (corr, c, varmap) = identity_correlation(levels, 4, 0, cosine);
            let data = varmap.data().lock().unwrap();
            let proj = &data["correlation.proj.weight"];
            proj.set(&(proj.as_tensor() * shrink).unwrap()).unwrap();
            drop(data);
            let taps = two_cells_apart(c, (h, w));
            (corr.weights(&taps, &sweep).unwrap(), taps, c)
        };
        let mean_peak = |p: &Tensor| {
            let peak = p.max(1).unwrap().mean_all().unwrap();
            peak.to_scalar::<f32>().unwrap()
        };
        // the raw cost is bilinear in the projection: shrunk 100x, its volume is flat
        let (raw, _, _) = weights_at(false, 1.0);
        let (raw_shrunk, _, _) = weights_at(false, 0.01);
        assert!(mean_peak(&raw) > 0.9, "{}", mean_peak(&raw));
        assert!(mean_peak(&raw_shrunk) < 0.5, "{}", mean_peak(&raw_shrunk));
        // the cosine cost does not see the projection's scale
        let (cosine, taps, c) = weights_at(true, 1.0);
        let (cosine_shrunk, _, _) = weights_at(true, 0.01);
        let gap = (&cosine - &cosine_shrunk).unwrap().abs().unwrap();
        let gap = gap.max_all().unwrap().to_scalar::<f32>().unwrap();
        assert!(gap < 1e-5, "{gap}");
        // and is the softmax of 10 x cos(master cell, reference cell j - k), by hand at (1, 8)
        let t: Vec<Vec<Vec<Vec<f32>>>> = (0..2)
            .map(|view| taps.get(view).unwrap().to_vec3().unwrap())
            .collect();
        let (y, x) = (1, 8);
        let feature = |view: usize, col: usize| -> Vec<f64> {
            (0..c).map(|ch| t[view][ch][y][col] as f64).collect()
        };
        let norm = |v: Vec<f64>| v.iter().map(|a| a * a).sum::<f64>().sqrt();
        let logits: Vec<f64> = (0..levels)
            .map(|k| {
                let (m, r) = (feature(0, x), feature(1, x - k));
                let dot: f64 = m.iter().zip(&r).map(|(a, b)| a * b).sum();
                COSINE_SCALE_INIT * dot / (norm(m) * norm(r))
            })
            .collect();
        let total: f64 = logits.iter().map(|l| l.exp()).sum();
        let p3: Vec<Vec<Vec<f32>>> = cosine.squeeze(0).unwrap().to_vec3().unwrap();
        for (k, l) in logits.iter().enumerate() {
            let expected = l.exp() / total;
            assert!(
                (p3[k][y][x] as f64 - expected).abs() < 1e-5,
                "step {k}: {} against {expected}",
                p3[k][y][x]
            );
        }
    }
}
