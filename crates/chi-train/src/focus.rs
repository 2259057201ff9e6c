//! Attention focus against texture: the paper's Figure 4 says that queries in textured areas
//! attend to few reference tokens (focused, low entropy) and queries in texture-less areas
//! spread their attention (dispersed, high entropy). [`attention_focus`] measures that over
//! whole frames: per DCR block, the entropy of every query's combined attention (mean over
//! modes, divided by `ln N` so 1 is uniform over the `N` tokens) against its patch's
//! texture (standard deviation of the master luminance inside the patch), summarised by
//! Spearman's rank correlation and the mean entropy of the most and least textured quarter.
//! Fisheye queries whose patch centre lies outside the image circle are left out.
//!
//! Entropy alone cannot tell matching from any other way of concentrating attention, so each
//! query is also compared with its ground-truth correspondence: the reference token under the
//! projection of its patch centre's ground-truth point ([`match_tokens`]). For the queries
//! whose match is another token than their own position (where a point at infinity would
//! be), the summary gives the mean attention on the match token, on the own-position token
//! and of uniform attention, and how often the match gets more than the own position.

use candle_core::Device;
use chi_geometry::{StereoRig, View};
use chi_model::{ChiTransformer, Queries};
use glam::DVec2;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::data::{mask_flags, target_point, DataError, StereoData};
use crate::input_size::{check_data_size, InputSizeError};
use crate::rig_inputs::RigInputs;

/// Entropy and texture of one query token.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TokenFocus {
    /// Standard deviation of the luminance (Rec. 709 weights, in [0, 1]) inside the patch.
    pub texture: f32,
    /// Entropy of the combined attention over the reference tokens, divided by `ln N`.
    pub entropy: f32,
    /// Attention at the ground-truth match, when the match is another token than the query's
    /// own position.
    pub matching: Option<TokenMatch>,
}

/// The combined attention (mean over modes) of one query at two reference tokens.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TokenMatch {
    /// On the token of the ground-truth correspondence.
    pub at_match: f32,
    /// On the token at the query's own grid position (the match of a point at infinity).
    pub at_own_position: f32,
    /// Pixels between the attention-weighted key offset `sum_k a_k (key_k - query)` and the
    /// ground-truth match's offset from the query's centre pixel: the disparity error of
    /// reading the attention as a soft argmax.
    pub offset_error: f32,
    /// The same with the attention read only within one token of its peak (renormalised
    /// there): the disparity error of a windowed soft argmax.
    pub peak_offset_error: f32,
}

/// Attention at the ground-truth matches of the queries whose match is not their own position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchFocus {
    /// Queries measured (match token differs from the own-position token).
    pub shifted: usize,
    /// Mean attention on the match token.
    pub at_match: f64,
    /// Mean attention on the own-position token.
    pub at_own_position: f64,
    /// Share of the queries that give the match token more attention than the own position.
    pub match_preferred: f64,
    /// Median [`TokenMatch::offset_error`] in pixels (0 in summaries written before it).
    #[serde(default)]
    pub offset_error_px: f64,
    /// Median [`TokenMatch::peak_offset_error`] in pixels (0 in summaries written before it).
    #[serde(default)]
    pub peak_offset_error_px: f64,
}

/// The summary of one DCR block over all frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// The attention of uniform attention: 1 / (number of valid reference tokens).
    pub uniform: f64,
    /// Attention at the ground-truth matches; `None` when no query's match is shifted.
    pub matching: Option<MatchFocus>,
    /// Attention around the ground-truth matches; `None` when no query's match is shifted.
    pub around_match: Option<MatchProfile>,
}

/// Mean attention in a window of reference tokens centred on the ground-truth match, over the
/// queries whose match is shifted: where attention peaks relative to the match.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchProfile {
    /// Window radius `R` in tokens.
    pub radius: usize,
    /// `mean[dy + R][dx + R]`: mean attention on the key at the match's grid position plus
    /// `(dx, dy)`, over the queries for which that key exists and is valid (`NaN` if none;
    /// `null` in JSON).
    #[serde(deserialize_with = "nan_from_null")]
    pub mean: Vec<Vec<f64>>,
}

/// Reads a table whose `NaN` entries JSON wrote as `null`.
fn nan_from_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
    let table: Vec<Vec<Option<f64>>> = Deserialize::deserialize(d)?;
    Ok(table
        .into_iter()
        .map(|row| row.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
        .collect())
}

/// Sums of attention around matches, turned into a [`MatchProfile`] at the end.
#[derive(Debug, Clone)]
struct ProfileSum {
    radius: usize,
    sum: Vec<f64>,
    count: Vec<usize>,
}

impl ProfileSum {
    fn new(radius: usize) -> Self {
        let cells = (2 * radius + 1).pow(2);
        Self {
            radius,
            sum: vec![0.0; cells],
            count: vec![0; cells],
        }
    }

    /// Adds the attention `row` of one query whose match is token `m` of a `(rows, cols)`
    /// grid; keys for which `is_key` is false are skipped.
    fn add(
        &mut self,
        row: &[f32],
        m: usize,
        (rows, cols): (usize, usize),
        is_key: impl Fn(usize) -> bool,
    ) {
        let r = self.radius as i64;
        let (mr, mc) = ((m / cols) as i64, (m % cols) as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                let (kr, kc) = (mr + dy, mc + dx);
                if kr < 0 || kc < 0 || kr >= rows as i64 || kc >= cols as i64 {
                    continue;
                }
                let k = kr as usize * cols + kc as usize;
                if is_key(k) {
                    let cell = ((dy + r) * (2 * r + 1) + dx + r) as usize;
                    self.sum[cell] += row[k] as f64;
                    self.count[cell] += 1;
                }
            }
        }
    }

    /// The means, or `None` when nothing was added.
    fn profile(&self) -> Option<MatchProfile> {
        let side = 2 * self.radius + 1;
        (self.count.iter().any(|&c| c > 0)).then(|| MatchProfile {
            radius: self.radius,
            mean: (0..side)
                .map(|y| {
                    (0..side)
                        .map(|x| self.sum[y * side + x] / self.count[y * side + x] as f64)
                        .collect()
                })
                .collect(),
        })
    }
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

/// Summarises the tokens of one block (see [`BlockFocus`]) measured against `keys` valid
/// reference tokens, with the block's attention `around_match`.
pub fn summarise(
    block: usize,
    tokens: &[TokenFocus],
    keys: f32,
    around_match: Option<MatchProfile>,
) -> BlockFocus {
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
        uniform: 1.0 / keys as f64,
        matching: summarise_matches(tokens),
        around_match,
    }
}

/// The [`MatchFocus`] of the tokens that have a shifted match.
fn summarise_matches(tokens: &[TokenFocus]) -> Option<MatchFocus> {
    let shifted: Vec<TokenMatch> = tokens.iter().filter_map(|t| t.matching).collect();
    if shifted.is_empty() {
        return None;
    }
    let n = shifted.len() as f64;
    let mean = |f: fn(&TokenMatch) -> f32| shifted.iter().map(|m| f(m) as f64).sum::<f64>() / n;
    Some(MatchFocus {
        shifted: shifted.len(),
        at_match: mean(|m| m.at_match),
        at_own_position: mean(|m| m.at_own_position),
        match_preferred: shifted
            .iter()
            .filter(|m| m.at_match > m.at_own_position)
            .count() as f64
            / n,
        offset_error_px: median_of(&shifted, |m| m.offset_error),
        peak_offset_error_px: median_of(&shifted, |m| m.peak_offset_error),
    })
}

/// The median of one quantity of the (non-empty) `shifted` queries.
fn median_of(shifted: &[TokenMatch], f: fn(&TokenMatch) -> f32) -> f64 {
    crate::metrics::median(&mut shifted.iter().map(|m| f64::from(f(m))).collect::<Vec<_>>())
}

/// A [`match_positions`] position measured from the query's centre pixel (`cP + P/2`, half a
/// pixel right of and below its token's centre `cP + P/2 - 1/2`): a match at zero disparity
/// lands on the query token's centre.
pub(crate) fn from_query_centre(position: DVec2, patch: usize) -> DVec2 {
    position - 0.5 / patch as f64
}

/// Pixels between `row`'s attention-weighted key offset from query `q` and the match at
/// `position` ([`match_positions`], token units), measured from the query's centre pixel
/// (`P/2` into its patch, `1/(2P)` token right of and below the token's centre). With `window
/// = Some(r)` only the keys within `r` tokens of the attention's peak count (renormalised).
fn offset_error(
    row: &[f32],
    q: usize,
    position: DVec2,
    (rows, cols): (usize, usize),
    patch: usize,
    window: Option<usize>,
) -> f32 {
    debug_assert_eq!(row.len(), rows * cols);
    let token = |k: usize| DVec2::new((k % cols) as f64, (k / cols) as f64);
    let peak = token(argmax(row));
    let counts =
        |k: usize| window.is_none_or(|r| (token(k) - peak).abs().max_element() <= r as f64 + 1e-9);
    let (mut sum, mut mass) = (DVec2::ZERO, 0.0);
    for (k, &a) in row.iter().enumerate().filter(|(k, _)| counts(*k)) {
        sum += token(k) * f64::from(a);
        mass += f64::from(a);
    }
    let said = sum / mass.max(1e-12) - token(q);
    let truth = from_query_centre(position, patch) - (token(q) + 0.5);
    ((said - truth).length() * patch as f64) as f32
}

/// The index of the largest entry (the first of equals).
fn argmax(row: &[f32]) -> usize {
    row.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (k, &a)| {
            if a > best.1 {
                (k, a)
            } else {
                best
            }
        })
        .0
}

/// The reference token of every query token's ground-truth correspondence (row-major over the
/// token grid): the token holding [`match_positions`]' position. `None` where that has none.
pub fn match_tokens(
    rig: &StereoRig,
    patch: usize,
    depth: &[f32],
    valid: &[bool],
) -> Vec<Option<usize>> {
    let cols = rig.camera.width as usize / patch;
    match_positions(rig, patch, depth, valid)
        .into_iter()
        .map(|m| m.map(|p| token_of(p, cols)))
        .collect()
}

/// The token (row-major, `cols` per row) holding `position` (token units, non-negative).
pub(crate) fn token_of(position: DVec2, cols: usize) -> usize {
    position.y as usize * cols + position.x as usize
}

/// Where every query token's ground-truth correspondence lies on the reference token grid
/// (row-major over the query tokens), in token units: token `(c, r)` covers `[c, c + 1) x
/// [r, r + 1)`, so its centre is `(c + 0.5, r + 0.5)`. The match is the reference-view
/// projection of the ground-truth point of the pixel `(c P + P/2, r P + P/2)` at the query
/// patch's centre, from the master view's [`target_depth`](crate::data::target_depth) `depth`
/// and `valid` flags (`H x W`). `None` where that pixel has no valid depth or the point
/// projects outside the reference image or its token grid.
pub fn match_positions(
    rig: &StereoRig,
    patch: usize,
    depth: &[f32],
    valid: &[bool],
) -> Vec<Option<DVec2>> {
    let reference = rig.camera_of(View::Reference);
    let (h, w) = (rig.camera.height as usize, rig.camera.width as usize);
    let (rows, cols) = (h / patch, w / patch);
    let mut out = Vec::with_capacity(rows * cols);
    for r in 0..rows {
        for c in 0..cols {
            let (x, y) = (c * patch + patch / 2, r * patch + patch / 2);
            let k = y * w + x;
            let matched = valid[k]
                .then(|| target_point(rig, DVec2::new(x as f64, y as f64), depth[k] as f64))
                .flatten()
                .and_then(|p| reference.project(rig.to_reference(p)))
                .filter(|q| reference.in_image(*q))
                .and_then(|q| {
                    // Pixel centres are integers, so token k covers [k P - 0.5, (k + 1) P - 0.5).
                    let m = (q + 0.5) / patch as f64;
                    (m.x >= 0.0 && m.y >= 0.0 && (m.x as usize) < cols && (m.y as usize) < rows)
                        .then_some(m)
                });
            out.push(matched);
        }
    }
    out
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

/// Why `chi focus` could not measure.
#[derive(Debug, thiserror::Error)]
pub enum FocusError {
    /// The dataset's images do not fit the model.
    #[error(transparent)]
    Size(#[from] InputSizeError),
    /// Reading a frame failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The model failed.
    #[error(transparent)]
    Model(#[from] chi_model::ModelError),
    /// A tensor operation failed.
    #[error("focus tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// Radius in tokens of [`MatchProfile`]'s window.
pub const PROFILE_RADIUS: usize = 3;

/// Measures the first `frames` frames of `data` (all when larger) and returns one summary
/// per DCR block (none for a monocular model) with every token's measurement. Advances
/// `progress` per frame.
pub fn attention_focus(
    model: &ChiTransformer,
    data: &StereoData,
    frames: usize,
    device: &Device,
    progress: &ProgressBar,
) -> Result<Vec<(BlockFocus, Vec<TokenFocus>)>, FocusError> {
    check_data_size(model, data)?;
    let rig = *data.rig();
    let patch = model.config().patch_size();
    let (h, w) = (rig.camera.height as usize, rig.camera.width as usize);
    let inputs = RigInputs::new(model, &rig, 1, device)?;
    let valid: Option<Vec<f32>> = inputs
        .key_valid
        .as_ref()
        .map(|m| m.flatten_all()?.to_vec1())
        .transpose()?;
    // ln of the number of valid keys: the entropy of uniform attention.
    let keys = valid
        .as_ref()
        .map_or(((h / patch) * (w / patch)) as f32, |v| v.iter().sum());
    let norm = keys.max(2.0).ln();
    let grid = (h / patch, w / patch);
    // the master's tokens with a ray are the queries; the reference's are the keys
    let queries = crate::key_mask::view_tokens(patch, &rig, View::Master);
    let mut tokens: Vec<Vec<TokenFocus>> = Vec::new();
    let mut profiles: Vec<ProfileSum> = Vec::new();
    let opts = inputs.options(false);
    let frames = frames.min(data.len());
    progress.set_length(frames as u64);
    for i in 0..frames {
        let batch = data.eval_batch(i, 1, device)?;
        let (_, intro) = model.introspect(&batch.master, &batch.reference, &opts, &Queries::All)?;
        let image: Vec<f32> = batch.master.flatten_all()?.to_vec1()?;
        let texture = patch_texture(&image, (h, w), patch);
        let depth: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        let positions = match_positions(&rig, patch, &depth, &mask_flags(&batch.gt_valid)?);
        let matches: Vec<Option<usize>> = positions
            .iter()
            .map(|p| p.map(|p| token_of(p, grid.1)))
            .collect();
        let is_key = |k: usize| valid.as_ref().is_none_or(|v| v[k] > 0.5);
        let is_query = |k: usize| queries[k];
        tokens.resize(intro.blocks.len(), Vec::new());
        profiles.resize(intro.blocks.len(), ProfileSum::new(PROFILE_RADIUS));
        for ((block, out), profile) in intro.blocks.iter().zip(&mut tokens).zip(&mut profiles) {
            // (1, s, Q) -> mean over modes -> (Q,); (1, s, Q, N) -> (Q, N), Q = N queries.
            let entropy: Vec<f32> = block.entropy.mean(1)?.flatten_all()?.to_vec1()?;
            let attention: Vec<f32> = block.combined.mean(1)?.flatten_all()?.to_vec1()?;
            let n = texture.len();
            for (q, (&e, &t)) in entropy.iter().zip(&texture).enumerate() {
                if is_query(q) {
                    let row = &attention[q * n..(q + 1) * n];
                    let shifted = matches[q].filter(|&m| m != q && is_key(m));
                    if let Some(m) = shifted {
                        profile.add(row, m, grid, is_key);
                    }
                    out.push(TokenFocus {
                        texture: t,
                        entropy: e / norm,
                        matching: shifted.zip(positions[q]).map(|(m, position)| TokenMatch {
                            at_match: row[m],
                            at_own_position: row[q],
                            offset_error: offset_error(row, q, position, grid, patch, None),
                            peak_offset_error: offset_error(row, q, position, grid, patch, Some(1)),
                        }),
                    });
                }
            }
        }
        progress.inc(1);
    }
    Ok(tokens
        .into_iter()
        .zip(profiles)
        .enumerate()
        .map(|(b, (t, profile))| (summarise(b, &t, keys, profile.profile()), t))
        .collect())
}

/// The markdown table of [`attention_focus`]'s summaries.
pub fn to_markdown(blocks: &[BlockFocus]) -> String {
    let mut s = String::from(
        "| DCR block | tokens | Spearman(texture, entropy) | entropy, most textured 25 % | entropy, least textured 25 % | mean entropy | shifted queries | attention at match / own position / uniform | match > own position | disparity error (px, median): soft argmax / within 1 token of the peak |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for b in blocks {
        let matching = b
            .matching
            .as_ref()
            .map_or("| 0 | - | - | - |".to_string(), |m| {
                format!(
                    "| {} | {:.4} / {:.4} / {:.4} | {:.1} % | {:.2} / {:.2} |",
                    m.shifted,
                    m.at_match,
                    m.at_own_position,
                    b.uniform,
                    100.0 * m.match_preferred,
                    m.offset_error_px,
                    m.peak_offset_error_px
                )
            });
        s += &format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} {matching}\n",
            b.block,
            b.tokens,
            b.spearman,
            b.entropy_textured,
            b.entropy_textureless,
            b.entropy_mean
        );
    }
    let profiles: Vec<(usize, &MatchProfile)> = blocks
        .iter()
        .filter_map(|b| b.around_match.as_ref().map(|p| (b.block, p)))
        .collect();
    if let Some((_, first)) = profiles.first() {
        let r = first.radius as i64;
        let offsets: Vec<String> = (-r..=r).map(|d| format!("{d:+}")).collect();
        s += &format!(
            "\nMean attention along the match's token row, by key column minus match column (the query's own position is at + disparity):\n\n| DCR block | {} |\n|---|{}\n",
            offsets.join(" | "),
            "---|".repeat(offsets.len())
        );
        for (block, p) in profiles {
            let row: Vec<String> = p.mean[p.radius].iter().map(|v| format!("{v:.4}")).collect();
            s += &format!("| {block} | {} |\n", row.join(" | "));
        }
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
                matching: None,
            })
            .collect();
        let s = summarise(0, &tokens, 8.0, None);
        assert!((s.spearman + 1.0).abs() < 1e-12);
        assert!((s.entropy_textured - 0.35).abs() < 1e-6, "{s:?}");
        assert!((s.entropy_textureless - 0.95).abs() < 1e-6, "{s:?}");
        assert_eq!(s.tokens, 8);
    }

    fn pinhole_rig() -> StereoRig {
        // f = 32 px (90 degrees over 64 px), cx = 31.5, baseline 0.5 m: disparity 16 / z px.
        let camera = chi_geometry::Camera::pinhole_hfov(64, 32, 90.0).unwrap();
        StereoRig::new(camera, 0.5)
    }

    #[test]
    fn pinhole_matches_are_shifted_by_the_disparity_in_tokens() {
        let rig = pinhole_rig();
        let (w, h, patch) = (64, 32, 8);
        let mut valid = vec![true; w * h];
        // z = 1 m: 16 px = 2 tokens to the left; z = 4 m: 4 px, pixel 8c + 4 -> 8c, token c.
        for (z, shift) in [(1.0, 2), (4.0, 0)] {
            let m = match_tokens(&rig, patch, &vec![z; w * h], &valid);
            for r in 0..4 {
                for c in 0..8 {
                    let want = (c >= shift).then(|| r * 8 + c - shift);
                    assert_eq!(m[r * 8 + c], want, "z {z} token ({r}, {c})");
                }
            }
        }
        // No ground truth at the patch centre pixel (20, 12) of token (1, 2): no match.
        valid[12 * w + 20] = false;
        assert_eq!(
            match_tokens(&rig, patch, &vec![1.0; w * h], &valid)[10],
            None
        );
    }

    #[test]
    fn fisheye_matches_follow_the_equidistant_projection() {
        // Independent equidistant model: r = f theta about (cx, cy), f = 32 / (pi / 2).
        let camera = chi_geometry::Camera::equidistant_fov(64, 64, 180.0).unwrap();
        let rig = StereoRig::new(camera, 0.3);
        let (f, c0) = (32.0 / std::f64::consts::FRAC_PI_2, 31.5);
        let range = 0.8;
        let (w, patch) = (64usize, 8usize);
        let m = match_tokens(&rig, patch, &vec![range as f32; w * w], &vec![true; w * w]);
        let mut shifted = 0;
        for r in 0..8 {
            for c in 0..8 {
                let (x, y) = ((c * 8 + 4) as f64 - c0, (r * 8 + 4) as f64 - c0);
                let rho = x.hypot(y);
                let theta = rho / f;
                let half = std::f64::consts::FRAC_PI_2;
                let d = [theta.sin() * x / rho, theta.sin() * y / rho, theta.cos()];
                let p = [range * d[0] - 0.3, range * d[1], range * d[2]];
                let t2 = p[0].hypot(p[1]).atan2(p[2]);
                let s = f * t2 / p[0].hypot(p[1]);
                let (u, v) = (c0 + s * p[0], c0 + s * p[1]);
                let want = (theta <= half && t2 <= half)
                    .then(|| ((v + 0.5) / 8.0) as usize * 8 + ((u + 0.5) / 8.0) as usize);
                let got = m[r * 8 + c];
                if want.is_some() && got.is_some() {
                    shifted += usize::from(got != Some(r * 8 + c));
                }
                // Outside the 180-degree circle the pixel has no ray; inside, both agree.
                assert!(
                    got.is_none() || got == want,
                    "token ({r}, {c}): {got:?} vs {want:?}"
                );
                assert_eq!(got.is_some(), want.is_some(), "token ({r}, {c})");
            }
        }
        assert!(
            shifted > 10,
            "a 0.3 m baseline at 0.8 m moves most tokens: {shifted}"
        );
    }

    #[test]
    fn match_summary_averages_the_shifted_queries() {
        let token = |matching| TokenFocus {
            texture: 0.0,
            entropy: 0.5,
            matching,
        };
        let tokens = [
            token(Some(TokenMatch {
                at_match: 0.5,
                at_own_position: 0.1,
                offset_error: 1.0,
                peak_offset_error: 0.5,
            })),
            token(Some(TokenMatch {
                at_match: 0.1,
                at_own_position: 0.3,
                offset_error: 4.0,
                peak_offset_error: 1.5,
            })),
            token(None),
        ];
        let s = summarise(0, &tokens, 4.0, None);
        let m = s.matching.unwrap();
        assert_eq!(m.shifted, 2);
        assert!((m.at_match - 0.3).abs() < 1e-7 && (m.at_own_position - 0.2).abs() < 1e-7);
        assert!((m.match_preferred - 0.5).abs() < 1e-12);
        assert_eq!(m.offset_error_px, 2.5, "median of 1 and 4");
        assert_eq!(m.peak_offset_error_px, 1.0, "median of 0.5 and 1.5");
        assert_eq!(s.uniform, 0.25);
        assert_eq!(summarise(0, &tokens[2..], 4.0, None).matching, None);
    }

    #[test]
    fn the_soft_argmax_error_is_zero_at_the_exact_match_and_counts_pixels_otherwise() {
        // 1 x 4 grid of 8 px tokens, query 2 (centre pixel 20); a match at pixel 12, one token
        // left: position (12 + 0.5) / 8 = 1.5625 tokens, row 0.5625
        let position = DVec2::new(12.5 / 8.0, 4.5 / 8.0);
        let onehot = [0.0, 1.0, 0.0, 0.0];
        assert!(offset_error(&onehot, 2, position, (1, 4), 8, None).abs() < 1e-6);
        // half on the match, half on the own position: the soft argmax says 4 px, not 8
        let split = [0.0, 0.5, 0.5, 0.0];
        assert!((offset_error(&split, 2, position, (1, 4), 8, None) - 4.0).abs() < 1e-5);
        // a match at pixel 10 (2 px further) with all attention on token 1: 2 px off
        let further = DVec2::new(10.5 / 8.0, 4.5 / 8.0);
        assert!((offset_error(&onehot, 2, further, (1, 4), 8, None) - 2.0).abs() < 1e-5);
        // the peak window: mass two tokens from the peak (token 3) no longer pulls the offset
        let far_mass = [0.0, 0.6, 0.0, 0.4];
        assert!((offset_error(&far_mass, 2, position, (1, 4), 8, None) - 6.4).abs() < 1e-5);
        assert!(offset_error(&far_mass, 2, position, (1, 4), 8, Some(1)).abs() < 1e-6);
    }

    #[test]
    fn profile_averages_attention_around_the_match() {
        // 2 x 4 grid, radius 1, match at token 5 (row 1, column 1); key 6 is not valid.
        let row: Vec<f32> = (0..8).map(|k| k as f32 / 10.0).collect();
        let mut sum = ProfileSum::new(1);
        sum.add(&row, 5, (2, 4), |k| k != 6);
        sum.add(&row, 5, (2, 4), |k| k != 6);
        let p = sum.profile().unwrap();
        // Row dy = -1 holds keys 0, 1, 2; row dy = 0 keys 4, 5 (6 invalid); row dy = +1 is
        // outside the grid.
        assert_eq!(
            p.mean[0]
                .iter()
                .map(|v| (v * 10.0).round())
                .collect::<Vec<_>>(),
            [0.0, 1.0, 2.0]
        );
        assert!((p.mean[1][0] - 0.4).abs() < 1e-7 && (p.mean[1][1] - 0.5).abs() < 1e-7);
        assert!(p.mean[1][2].is_nan() && p.mean[2].iter().all(|v| v.is_nan()));
        assert_eq!(ProfileSum::new(1).profile(), None);
    }
}
