//! Attention maps and epipolar curves of chosen query tokens, from
//! [`chi_model::Introspection`]: per DCR layer the content, positional and combined attention
//! upsampled and overlaid on the reference image, the query marked on the master image, the
//! learned curve (valley of the positional score), the calibrated curve (the fit of the
//! analytic curve that `gpca.init = "calibrated"` starts from) and the analytic epipolar curve.

use std::str::FromStr;

use candle_core::{DType, Tensor};
use chi_geometry::{epipolar_curve, inverse_depth_samples, Rig, RigPair, StereoRig, View};
use chi_model::config::{GpcaInit, ScoreForm};
use chi_model::{ChiConfig, DcrIntrospection, Introspection};
use glam::DVec2;
use rerun::blueprint::{Blueprint, ContainerLike, Spatial2DView};
use rerun::{Image, LineStrips2D, Points2D, RecordingStream};

use crate::curves::{learned_curve_segments, token_to_rerun_px};
use crate::dataset::{dataset_blueprint, image_entity};
use crate::{log, turbo, RerunError};

/// Colour of the learned curves.
const LEARNED_COLOR: [u8; 3] = [255, 0, 255];
/// Colour of the analytic epipolar curves.
const ANALYTIC_COLOR: [u8; 3] = [0, 255, 64];
/// Colour of the calibrated curves.
const CALIBRATED_COLOR: [u8; 3] = [255, 160, 0];
/// Overlays draw above the image (images draw at -10 by default) and below lines and points.
const OVERLAY_DRAW_ORDER: f32 = 0.0;
/// Ranges (metres) sampled along a query's ray for the analytic curve.
const CURVE_NEAR_M: f64 = 0.05;
const CURVE_FAR_M: f64 = 1e5;
const CURVE_SAMPLES: usize = 512;

/// A master-view query token by token-grid row and column, written `ROW,COL` (the paper's
/// Figure 4 uses (12,45), (13,11), (5,22), (10,39), (7,66)).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueryToken {
    /// Token-grid row.
    pub row: usize,
    /// Token-grid column.
    pub col: usize,
}

impl QueryToken {
    /// Row-major token index on a grid with `cols` columns.
    pub fn index(&self, cols: usize) -> usize {
        self.row * cols + self.col
    }

    /// Entity-path name, `q{row}_{col}`.
    pub fn name(&self) -> String {
        format!("q{}_{}", self.row, self.col)
    }
}

impl FromStr for QueryToken {
    type Err = RerunError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || {
            RerunError::Input(format!(
                "query token '{s}': expected ROW,COL (two non-negative integers)"
            ))
        };
        let (r, c) = s.split_once(',').ok_or_else(bad)?;
        Ok(Self {
            row: r.trim().parse().map_err(|_| bad())?,
            col: c.trim().parse().map_err(|_| bad())?,
        })
    }
}

/// Entity of a query's attention overlays for DCR block `block` (on the image of the pair's
/// reference camera).
pub fn attention_entity(pair: &RigPair, query: QueryToken, block: usize) -> String {
    format!(
        "{}/attention/{}/dcr{block}",
        image_entity(&pair.reference),
        query.name()
    )
}

/// Entity of a query's epipolar curves (on the image of the pair's reference camera).
pub fn epipolar_entity(pair: &RigPair, query: QueryToken) -> String {
    format!(
        "{}/epipolar/{}",
        image_entity(&pair.reference),
        query.name()
    )
}

/// Queries of an introspection, as (row, col) tokens.
fn queries_of(intro: &Introspection) -> Vec<QueryToken> {
    let cols = intro.grid.1.max(1);
    intro.blocks.first().map_or_else(Vec::new, |b| {
        b.queries
            .iter()
            .map(|&i| QueryToken {
                row: i / cols,
                col: i % cols,
            })
            .collect()
    })
}

/// Logs, at the current time, the attention of every query of `intro` (batch element 0): the
/// queries on the master image, per DCR block `content/mode{m}`, `positional` and
/// `combined/mode{m}` overlays, `learned/dcr{j}` curves, the `calibrated` curve (`calibrated`:
/// the coefficients per query, in `intro`'s order; none logged for a `None`) and the `analytic`
/// curve. `rig` is the stereo pair `pair` at the model's input resolution (its images are
/// `grid * patch` pixels).
pub fn log_attention(
    rec: &RecordingStream,
    intro: &Introspection,
    cfg: &ChiConfig,
    rig: &StereoRig,
    pair: &RigPair,
    calibrated: &[Option<[f64; 6]>],
) -> Result<(), RerunError> {
    let patch = cfg.patch_size();
    let (rows, cols) = intro.grid;
    let (w, h) = (cols * patch, rows * patch);
    if (rig.camera.width as usize, rig.camera.height as usize) != (w, h) {
        return Err(RerunError::Input(format!(
            "the rig's images are {}x{}, the model saw {w}x{h} ({cols}x{rows} tokens of {patch} px)",
            rig.camera.width, rig.camera.height
        )));
    }
    let queries = queries_of(intro);
    let master_px: Vec<[f32; 2]> = queries
        .iter()
        .map(|q| token_to_rerun_px([q.col as f64, q.row as f64], patch))
        .collect();
    let labels: Vec<String> = queries
        .iter()
        .map(|q| format!("({},{})", q.row, q.col))
        .collect();
    let marks = Points2D::new(master_px)
        .with_labels(labels)
        .with_colors([LEARNED_COLOR])
        .with_radii([rerun::Radius::new_ui_points(5.0)]);
    log(
        rec,
        &format!("{}/queries", image_entity(&pair.master)),
        &marks,
    )?;
    for (qi, &query) in queries.iter().enumerate() {
        for (j, block) in intro.blocks.iter().enumerate() {
            let base = attention_entity(pair, query, j);
            log_block_maps(rec, block, qi, &base, intro.grid, (w, h))?;
            if let Some(coeffs) = &block.coefficients {
                let v = coeffs
                    .to_dtype(DType::F64)?
                    .get(query.row)?
                    .get(query.col)?
                    .to_vec1::<f64>()?;
                let v: [f64; 6] = v.try_into().map_err(|_| {
                    RerunError::Input("curve coefficients are not 6 numbers".into())
                })?;
                log(
                    rec,
                    &format!("{}/learned/dcr{j}", epipolar_entity(pair, query)),
                    &curve_strips(v, cfg, query, intro.grid, LEARNED_COLOR),
                )?;
            }
        }
        if let Some(v) = calibrated.get(qi).copied().flatten() {
            log(
                rec,
                &format!("{}/calibrated", epipolar_entity(pair, query)),
                &curve_strips(v, cfg, query, intro.grid, CALIBRATED_COLOR),
            )?;
        }
        let analytic = LineStrips2D::new(analytic_curve(rig, query, patch))
            .with_colors([ANALYTIC_COLOR])
            .with_radii([rerun::Radius::new_ui_points(1.0)]);
        log(
            rec,
            &format!("{}/analytic", epipolar_entity(pair, query)),
            &analytic,
        )?;
    }
    Ok(())
}

/// The curve of coefficients `v` of `query` in `cfg`'s score form, in Rerun pixels: its
/// valley or zero set ([`learned_curve_segments`]), and for a model whose curves start as
/// one-sided bowls (`gpca.init = "calibrated_segment"`, which have no zero set but a centre)
/// the rim `q = 1` of the band they hold the attention in, in either score form.
fn curve_strips(
    mut v: [f64; 6],
    cfg: &ChiConfig,
    query: QueryToken,
    grid: (usize, usize),
    color: [u8; 3],
) -> LineStrips2D {
    let form = if cfg.gpca.init == GpcaInit::CalibratedSegment {
        v[0] -= 1.0;
        ScoreForm::Conic
    } else {
        cfg.gpca.score
    };
    let patch = cfg.patch_size();
    let strips: Vec<Vec<[f32; 2]>> = learned_curve_segments(v, form, (query.row, query.col), grid)
        .into_iter()
        .map(|s| s.iter().map(|&p| token_to_rerun_px(p, patch)).collect())
        .collect();
    LineStrips2D::new(strips)
        .with_colors([color])
        .with_radii([rerun::Radius::new_ui_points(1.0)])
}

/// The analytic epipolar curve of the query's patch centre (`chi_geometry::epipolar_curve`),
/// split into the runs that lie inside the reference image.
fn analytic_curve(rig: &StereoRig, query: QueryToken, patch: usize) -> Vec<Vec<[f32; 2]>> {
    let p = patch as f64;
    let px = DVec2::new(
        (query.col as f64 + 0.5) * p - 0.5,
        (query.row as f64 + 0.5) * p - 0.5,
    );
    let ranges = inverse_depth_samples(CURVE_NEAR_M, CURVE_FAR_M, CURVE_SAMPLES);
    let reference = rig.camera_of(View::Reference);
    let (mut runs, mut run) = (Vec::new(), Vec::new());
    for q in epipolar_curve(rig, px, &ranges) {
        if reference.in_image(q) {
            run.push(crate::to_rerun_px(q.x, q.y));
        } else if !run.is_empty() {
            runs.push(std::mem::take(&mut run));
        }
    }
    runs.push(run);
    runs.retain(|r| r.len() > 1);
    runs
}

/// The content, positional and combined overlays of query `qi` of one block under `base`
/// ([`attention_entity`]).
fn log_block_maps(
    rec: &RecordingStream,
    block: &DcrIntrospection,
    qi: usize,
    base: &str,
    grid: (usize, usize),
    size: (usize, usize),
) -> Result<(), RerunError> {
    let per_mode = |t: &Tensor, name: &str| -> Result<(), RerunError> {
        let t = t.get(0)?;
        for m in 0..t.dim(0)? {
            log(
                rec,
                &format!("{base}/{name}/mode{m}"),
                &overlay(&t.get(m)?.get(qi)?, grid, size)?,
            )?;
        }
        Ok(())
    };
    per_mode(&block.content, "content")?;
    per_mode(&block.combined, "combined")?;
    if let Some(p) = &block.positional {
        log(
            rec,
            &format!("{base}/positional"),
            &overlay(&p.get(0)?.get(qi)?, grid, size)?,
        )?;
    }
    Ok(())
}

/// An attention row `(N,)` on the token grid, bilinearly upsampled to `size` (w, h), divided by
/// its maximum and drawn with Turbo, opacity proportional to the value.
fn overlay(
    attn: &Tensor,
    (rows, cols): (usize, usize),
    (w, h): (usize, usize),
) -> Result<Image, RerunError> {
    let map = attn.to_dtype(DType::F32)?.reshape((1, 1, rows, cols))?;
    let up = chi_nn::resize::resize_bilinear(&map, h, w, false)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    let max = up.iter().copied().fold(0.0f32, f32::max);
    let scale = if max > 0.0 { 1.0 / max } else { 0.0 };
    let rgba: Vec<u8> = up
        .iter()
        .flat_map(|&a| {
            let v = (a * scale).clamp(0.0, 1.0);
            let [r, g, b] = turbo(v);
            [r, g, b, (v * 200.0).round() as u8]
        })
        .collect();
    Ok(Image::from_rgba32(rgba, [w as u32, h as u32]).with_draw_order(OVERLAY_DRAW_ORDER))
}

/// The dataset layout plus, per query, a view of the reference image with the last block's
/// combined attention (mode 0) and both curves, and a view of the master image with the queries.
pub fn attention_blueprint(rig: &Rig, pair: &RigPair, intro: &Introspection) -> Blueprint {
    let last = intro.blocks.len().saturating_sub(1);
    let mut extra: Vec<ContainerLike> = vec![Spatial2DView::new("queries")
        .with_origin(format!("/{}", image_entity(&pair.master)))
        .with_contents(["+ $origin/rgb", "+ $origin/queries"])
        .into()];
    extra.extend(queries_of(intro).into_iter().map(|q| -> ContainerLike {
        Spatial2DView::new(format!("({},{}) attention, curves", q.row, q.col))
            .with_origin(format!("/{}", image_entity(&pair.reference)))
            .with_contents([
                "+ $origin/rgb".to_string(),
                format!("+ /{}/combined/mode0", attention_entity(pair, q, last)),
                format!("+ /{}/**", epipolar_entity(pair, q)),
            ])
            .into()
    }));
    dataset_blueprint(rig, extra)
}
