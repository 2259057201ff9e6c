//! The training loss of the paper (section "Training"): photometric reprojection error of both
//! views (kappa/2 (1 - SSIM) + (1 - kappa) L1, weights omega and 1 - omega) masked by the
//! upsampled heat of the last DCR block, edge-aware smoothness of mean-normalised inverse depth,
//! and the U / Lambda regularisers; plus the official code's variants and an optional
//! supervised term on ground truth.

use candle_core::{Result, Tensor};
use chi_geometry::View;
use chi_model::{regularization, ChiOutput, ChiTransformer, RegularizerForm};
use serde::{Deserialize, Serialize};

use crate::correspondence::{correspondence_loss, match_targets, MatchTargets};
use crate::data::Batch;
use crate::reprojection::Reprojector;
use crate::stereo_hints::{batch_hints, StereoHints};
use chi_model::dcr_block::CaTrace;
use chi_model::decoder::head::StereoReadout;
use chi_nn::photometric;
use chi_nn::smoothness::{edge_aware_smoothness, forward_differences};

/// Which photometric error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhotometricForm {
    /// kappa/2 (1 - SSIM) + (1 - kappa) |X - Y|.
    Paper,
    /// The official code: 0.4 (1 - SSIM)/2 + 0.5 (1 - SSIM of gradient-magnitude images)/2 + 0.1 |X - Y|.
    Official,
}

/// What the smoothness term regularises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothnessOn {
    /// Mean-normalised inverse depth (the paper).
    InverseDepth,
    /// Mean-normalised depth (the official code).
    Depth,
}

/// Loss weights and variants (`[loss]` in a training config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// Weight of the photometric term in the total (1 in the paper; 0 with `supervised > 0`
    /// trains on the renderer's depth alone, the supervised rungs of the sanity ladder).
    pub photometric_weight: f64,
    /// Weight of the master view's photometric error (the reference gets 1 - omega).
    pub omega: f64,
    /// SSIM / L1 balance kappa.
    pub kappa: f64,
    /// mu_s, weight of the smoothness term.
    pub smoothness: f64,
    /// mu_o, weight of L_o(U).
    pub orthogonality: f64,
    /// mu_lambda, weight of L_Lambda.
    pub lambda: f64,
    /// Multiply the photometric error by the upsampled heat of the last DCR block (detached, so
    /// the loss cannot be lowered by lowering heat).
    pub heat_mask: bool,
    /// Photometric error form.
    pub photometric: PhotometricForm,
    /// Smoothness target.
    pub smoothness_on: SmoothnessOn,
    /// Regulariser formulas.
    pub regularizers: RegularizerForm,
    /// Weight of a supervised |log pred - log gt| term on valid ground truth (0 = self-supervised).
    pub supervised: f64,
    /// Weight of the correspondence loss on the cross-attention at the renderer's matches
    /// ([`crate::correspondence`]; 0, the paper, leaves the attention unsupervised).
    pub correspondence: f64,
    /// Which keys the correspondence loss's targets name: the nearest token (default) or a
    /// bilinear split that lets the attention say sub-token disparities.
    pub correspondence_targets: MatchTargets,
    /// Weight of a binary cross-entropy that teaches the blend's confidence
    /// (`disparity_head = "blend"`) where the stereo-only depth is right: its target is 1 on
    /// valid ground truth where that depth is within a factor 1.25 of the truth, else 0
    /// ([`confidence_loss`]; 0 leaves the confidence to the depth loss alone).
    pub confidence: f64,
    /// Weight of the supervised `|log z - log gt|` on the blend's stereo-only depth
    /// ([`StereoReadout::depth`], `disparity_head = "blend"`): it trains the disparity readout
    /// directly, not only through the blended depth where the confidence lets it in (0: off).
    pub stereo_supervised: f64,
    /// Weight of the photometric error of the master warped with the blend's stereo-only depth
    /// ([`StereoReadout::depth`], `disparity_head = "blend"`): the self-supervised counterpart
    /// of `stereo_supervised`, the correlation's own signal without ground truth (0: off).
    pub stereo_photometric: f64,
    /// Weight of the expected photometric error of the correlation's step distribution
    /// ([`sweep_photometric`], a model with `correlation`): every step's warp is scored, so
    /// the gradient reaches every inverse depth of the sweep, not only the pixels next to the
    /// current estimate (0: off; not in the paper).
    pub sweep_photometric: f64,
    /// Weight of `|ln mono - ln hint|` on the blend's monocular depth
    /// ([`StereoReadout::mono`]) at the left-right-checked proxy depths of
    /// [`crate::stereo_hints`] (a model with `correlation` and `disparity_head = "blend"`): the
    /// monocular branch learns depth from what a classical matcher finds in the pair, no ground
    /// truth (0: off; not in the paper).
    pub mono_hints: f64,
    /// Weight of a binary cross-entropy that teaches the blend's confidence from the proxy
    /// depths: its target is 1 where a pixel has a hint and the stereo-only depth is within a
    /// factor [`CONFIDENT_RATIO`] of it, 0 elsewhere inside the view, so pixels no matcher can
    /// confirm (unmatched borders, occlusions) go to the monocular branch (0: off).
    pub hint_confidence: f64,
    /// Weight of `|ln depth - ln hint|` on the model's depth (the blend's output) at the
    /// proxy depths of [`crate::stereo_hints`]: the hints take the place of the renderer's depth
    /// in `supervised` (0: off; not in the paper).
    pub depth_hints: f64,
    /// Weight of the same on the blend's stereo-only depth ([`StereoReadout::depth`]): the hints
    /// in the place of the renderer's depth in `stereo_supervised` (0: off).
    pub stereo_depth_hints: f64,
    /// Weight of `|ln depth - ln hint|` on the reference view's depth (the shared decoder
    /// without a stereo cue: the monocular estimate of the reference image) at the reference
    /// view's own proxy depths ([`crate::stereo_hints::both_view_hints`]): its unmatched strip
    /// is on the right, so the decoder sees targets in the left columns, where the master's
    /// unmatched strip has none (0: off; needs the reference view's depth, which training
    /// always predicts).
    pub reference_depth_hints: f64,
}

impl LossConfig {
    /// Whether a term on the stereo hints is on ([`crate::stereo_hints`]).
    pub fn uses_hints(&self) -> bool {
        [
            self.mono_hints,
            self.hint_confidence,
            self.depth_hints,
            self.stereo_depth_hints,
            self.reference_depth_hints,
        ]
        .iter()
        .any(|&w| w > 0.0)
    }
}

impl Default for LossConfig {
    /// The paper's values: omega 0.6, kappa 0.85, mu_s 1e-4, mu_o 1e-7, mu_lambda 1e-3.
    fn default() -> Self {
        Self {
            photometric_weight: 1.0,
            omega: 0.6,
            kappa: 0.85,
            smoothness: 1e-4,
            orthogonality: 1e-7,
            lambda: 1e-3,
            heat_mask: true,
            photometric: PhotometricForm::Paper,
            smoothness_on: SmoothnessOn::InverseDepth,
            regularizers: RegularizerForm::Paper,
            supervised: 0.0,
            correspondence: 0.0,
            correspondence_targets: MatchTargets::Nearest,
            confidence: 0.0,
            stereo_supervised: 0.0,
            stereo_photometric: 0.0,
            sweep_photometric: 0.0,
            mono_hints: 0.0,
            hint_confidence: 0.0,
            depth_hints: 0.0,
            stereo_depth_hints: 0.0,
            reference_depth_hints: 0.0,
        }
    }
}

/// The loss and its terms (scalars).
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// What is minimised.
    pub total: Tensor,
    /// Masked photometric error of both views.
    pub photometric: Tensor,
    /// Edge-aware smoothness (unweighted).
    pub smoothness: Tensor,
    /// L_o (unweighted).
    pub orthogonality: Tensor,
    /// L_Lambda (unweighted).
    pub lambda: Tensor,
    /// Supervised log-depth error (unweighted; 0 when off).
    pub supervised: Tensor,
    /// Cross-entropy of the attention at the ground-truth matches (0 when off).
    pub correspondence: Tensor,
    /// Cross-entropy of the blend's confidence against where its stereo depth is right (0
    /// when off).
    pub confidence: Tensor,
    /// Supervised log-depth error of the blend's stereo-only depth (unweighted; 0 when off).
    pub stereo_supervised: Tensor,
    /// Photometric error of the master warped with the blend's stereo-only depth (unweighted;
    /// 0 when off).
    pub stereo_photometric: Tensor,
    /// Expected photometric error of the correlation's step distribution (unweighted; 0 when
    /// off).
    pub sweep_photometric: Tensor,
    /// Log-depth error of the blend's monocular depth at the proxy depths (unweighted; 0 when
    /// off).
    pub mono_hints: Tensor,
    /// Cross-entropy of the blend's confidence against where its stereo depth agrees with the
    /// proxy depths (unweighted; 0 when off).
    pub hint_confidence: Tensor,
    /// Log-depth error of the model's depth at the proxy depths (unweighted; 0 when off).
    pub depth_hints: Tensor,
    /// Log-depth error of the blend's stereo-only depth at the proxy depths (unweighted; 0
    /// when off).
    pub stereo_depth_hints: Tensor,
    /// Log-depth error of the reference view's depth at its own proxy depths (unweighted; 0
    /// when off).
    pub reference_depth_hints: Tensor,
}

impl LossTerms {
    /// (name, value) of every term, for logs and NaN checks.
    pub fn values(&self) -> Result<Vec<(&'static str, f32)>> {
        let named = [
            ("total", &self.total),
            ("photometric", &self.photometric),
            ("smoothness", &self.smoothness),
            ("orthogonality", &self.orthogonality),
            ("lambda", &self.lambda),
            ("supervised", &self.supervised),
            ("correspondence", &self.correspondence),
            ("confidence", &self.confidence),
            ("stereo_supervised", &self.stereo_supervised),
            ("stereo_photometric", &self.stereo_photometric),
            ("sweep_photometric", &self.sweep_photometric),
            ("mono_hints", &self.mono_hints),
            ("hint_confidence", &self.hint_confidence),
            ("depth_hints", &self.depth_hints),
            ("stereo_depth_hints", &self.stereo_depth_hints),
            ("reference_depth_hints", &self.reference_depth_hints),
        ];
        named
            .into_iter()
            .map(|(n, t)| Ok((n, t.to_scalar::<f32>()?)))
            .collect()
    }
}

/// Photometric error map `(B, 1, H, W)` between an image and its reconstruction (each
/// SSIM + L1 pair one fused op, [`chi_nn::photometric`]).
pub fn photometric_error(x: &Tensor, y: &Tensor, cfg: &LossConfig) -> Result<Tensor> {
    match cfg.photometric {
        PhotometricForm::Paper => photometric::photometric_error(x, y, cfg.kappa, 1.0 - cfg.kappa),
        PhotometricForm::Official => {
            let magnitude = |t: &Tensor| -> Result<Tensor> {
                let (gx, gy) = forward_differences(t)?;
                (gx.sqr()? + gy.sqr()?)?.affine(1.0, 1e-12)?.sqrt()
            };
            let grad = photometric::photometric_error(&magnitude(x)?, &magnitude(y)?, 0.5, 0.0)?;
            photometric::photometric_error(x, y, 0.4, 0.1)? + grad
        }
    }
}

/// Edge-aware smoothness of one view's depth `(B, 1, H, W)` given its image (one fused op,
/// [`chi_nn::smoothness`]).
pub fn smoothness(depth: &Tensor, image: &Tensor, on: SmoothnessOn) -> Result<Tensor> {
    edge_aware_smoothness(depth, image, on == SmoothnessOn::InverseDepth)
}

/// Computes every term for one batch, its forward output and the cross-attention traces.
pub fn compute(
    out: &ChiOutput,
    traces: &[CaTrace],
    batch: &Batch,
    rep: &Reprojector,
    model: &ChiTransformer,
    cfg: &LossConfig,
) -> Result<LossTerms> {
    let (_, _, h, w) = batch.master.dims4()?;
    let master_depth = &out.master_depth;
    let (warped_m, valid_m) = rep.warp(&batch.reference, master_depth, View::Master)?;
    let pe_m = photometric_error(&batch.master, &warped_m, cfg)?;
    let mut weighted = pe_m.mul(&valid_m)?.affine(cfg.omega, 0.0)?;
    let mut weight = valid_m.affine(cfg.omega, 0.0)?;
    let mut smooth = smoothness(master_depth, &batch.master, cfg.smoothness_on)?;
    if let Some(ref_depth) = &out.reference_depth {
        let (warped_r, valid_r) = rep.warp(&batch.master, ref_depth, View::Reference)?;
        let pe_r = photometric_error(&batch.reference, &warped_r, cfg)?;
        weighted = (weighted + pe_r.mul(&valid_r)?.affine(1.0 - cfg.omega, 0.0)?)?;
        weight = (weight + valid_r.affine(1.0 - cfg.omega, 0.0)?)?;
        smooth = ((smooth + smoothness(ref_depth, &batch.reference, cfg.smoothness_on)?)? * 0.5)?;
    }
    if cfg.heat_mask {
        let heat = chi_nn::resize::resize_bilinear(&out.last_heat, h, w, false)?.detach();
        weighted = weighted.mul(&heat)?;
    }
    let photometric = weighted.sum_all()?.div(&(weight.sum_all()? + 1e-6)?)?;
    let reg = regularization(model, cfg.regularizers)?;
    let zero = || Tensor::zeros((), candle_core::DType::F32, master_depth.device());
    let supervised = if cfg.supervised > 0.0 {
        log_depth_error(master_depth, &batch.gt_depth, &batch.gt_valid)?
    } else {
        zero()?
    };
    let total = (((photometric.affine(cfg.photometric_weight, 0.0)?
        + smooth.affine(cfg.smoothness, 0.0)?)?
        + reg.orthogonality.affine(cfg.orthogonality, 0.0)?)?
        + reg.lambda.affine(cfg.lambda, 0.0)?)?;
    let total = (total + supervised.affine(cfg.supervised, 0.0)?)?;
    let correspondence = if cfg.correspondence > 0.0 {
        let (targets, count) = match_targets(
            batch,
            model.config().patch_size(),
            cfg.correspondence_targets,
        )?;
        correspondence_loss(traces, &targets, count)?
    } else {
        Tensor::zeros((), candle_core::DType::F32, master_depth.device())?
    };
    let total = (total + correspondence.affine(cfg.correspondence, 0.0)?)?;
    let confidence = match (&out.master_readout, cfg.confidence > 0.0) {
        (Some(readout), true) => confidence_loss(readout, &batch.gt_depth, &batch.gt_valid)?,
        _ => Tensor::zeros((), candle_core::DType::F32, master_depth.device())?,
    };
    let total = (total + confidence.affine(cfg.confidence, 0.0)?)?;
    let stereo_supervised = match (&out.master_readout, cfg.stereo_supervised > 0.0) {
        (Some(readout), true) => log_depth_error(&readout.depth, &batch.gt_depth, &batch.gt_valid)?,
        _ => zero()?,
    };
    let total = (total + stereo_supervised.affine(cfg.stereo_supervised, 0.0)?)?;
    let stereo_photometric = match (&out.master_readout, cfg.stereo_photometric > 0.0) {
        (Some(readout), true) => master_photometric(batch, rep, &readout.depth, cfg)?,
        _ => zero()?,
    };
    let total = (total + stereo_photometric.affine(cfg.stereo_photometric, 0.0)?)?;
    let hinted = cfg.uses_hints();
    let sweep = match (&out.sweep_weights, model.config().correlation) {
        (Some(weights), Some(corr)) if cfg.sweep_photometric > 0.0 || hinted => Some((
            weights,
            sweep_errors(batch, rep, weights.dim(1)?, corr.step, cfg)?,
        )),
        _ => None,
    };
    let sweep_photometric = match &sweep {
        Some((weights, errors)) if cfg.sweep_photometric > 0.0 => {
            expected_sweep_error(weights, errors)?
        }
        _ => zero()?,
    };
    let total = (total + sweep_photometric.affine(cfg.sweep_photometric, 0.0)?)?;
    let [mono_hints, hint_confidence, depth_hints, stereo_depth_hints, reference_depth_hints] =
        match (&out.master_readout, &sweep) {
            (Some(readout), Some((_, errors))) if hinted => {
                let both = cfg.reference_depth_hints > 0.0;
                let mut views = batch_hints(batch, rep, errors, cfg, both)?.into_iter();
                let hints = views.next().expect("the master's hints come first");
                let reference = match views.next() {
                    Some(reference) => {
                        let Some(depth) = &out.reference_depth else {
                            candle_core::bail!(
                                "loss.reference_depth_hints needs the reference view's depth: \
                                 run the forward with both views"
                            )
                        };
                        log_depth_error(depth, &reference.depth, &reference.valid)?
                    }
                    None => zero()?,
                };
                let on = |weight: f64, term: &dyn Fn() -> Result<Tensor>| {
                    if weight > 0.0 {
                        term()
                    } else {
                        zero()
                    }
                };
                let at_hints = |depth: &Tensor| log_depth_error(depth, &hints.depth, &hints.valid);
                [
                    on(cfg.mono_hints, &|| at_hints(&readout.mono))?,
                    on(cfg.hint_confidence, &|| {
                        hint_confidence_loss(readout, &hints, rep.own_valid(View::Master))
                    })?,
                    on(cfg.depth_hints, &|| at_hints(master_depth))?,
                    on(cfg.stereo_depth_hints, &|| at_hints(&readout.depth))?,
                    reference,
                ]
            }
            _ => [zero()?, zero()?, zero()?, zero()?, zero()?],
        };
    let total = (total + mono_hints.affine(cfg.mono_hints, 0.0)?)?;
    let total = (total + hint_confidence.affine(cfg.hint_confidence, 0.0)?)?;
    let total = (total + depth_hints.affine(cfg.depth_hints, 0.0)?)?;
    let total = (total + stereo_depth_hints.affine(cfg.stereo_depth_hints, 0.0)?)?;
    let total = (total + reference_depth_hints.affine(cfg.reference_depth_hints, 0.0)?)?;
    Ok(LossTerms {
        total,
        photometric,
        smoothness: smooth,
        orthogonality: reg.orthogonality,
        lambda: reg.lambda,
        supervised,
        correspondence,
        confidence,
        stereo_supervised,
        stereo_photometric,
        sweep_photometric,
        mono_hints,
        hint_confidence,
        depth_hints,
        stereo_depth_hints,
        reference_depth_hints,
    })
}

/// Mean photometric error of the master against the reference warped into it with `depth`
/// (the master's), over the pixels the warp reaches.
pub fn master_photometric(
    batch: &Batch,
    rep: &Reprojector,
    depth: &Tensor,
    cfg: &LossConfig,
) -> Result<Tensor> {
    let (warped, valid) = rep.warp(&batch.reference, depth, View::Master)?;
    let pe = photometric_error(&batch.master, &warped, cfg)?;
    pe.mul(&valid)?.sum_all()?.div(&(valid.sum_all()? + 1e-6)?)
}

/// The photometric error of every step of a correlation sweep on the stride-4 cells.
pub struct SweepErrors {
    /// `(B, levels, H/4, W/4)`: the view against the other warped into it with the constant
    /// depth of step `k` (inverse depth `k step / (f B)`, [`crate::sweep`]), averaged over the
    /// valid pixels of each cell's 5x5 block (pixels `4c - 2 ..= 4c + 2` around the cell centre
    /// `4c`); 0 where none is valid. A function of the images alone (no gradient).
    pub errors: Tensor,
    /// `(B, levels, H/4, W/4)`: the share of each cell's 5x5 block (zero outside the image)
    /// whose warp at step `k` is valid.
    pub shares: Tensor,
    /// `(B, 1, H/4, W/4)`: 1 where a cell has a valid pixel at some step (inside a fisheye
    /// circle), else 0.
    pub covered: Tensor,
    /// Pixels of disparity between steps (`step` of [`crate::sweep::step_inverse_depth`]).
    pub step: usize,
}

/// [`SweepErrors`] of a batch's master view for `levels` steps of `step` px.
pub fn sweep_errors(
    batch: &Batch,
    rep: &Reprojector,
    levels: usize,
    step: usize,
    cfg: &LossConfig,
) -> Result<SweepErrors> {
    view_sweep_errors(batch, rep, View::Master, levels, step, cfg)
}

/// [`SweepErrors`] of either view of a batch: the reference view sweeps its own cells against
/// the master (the same inverse depths, measured from the reference camera).
pub fn view_sweep_errors(
    batch: &Batch,
    rep: &Reprojector,
    view: View,
    levels: usize,
    step: usize,
    cfg: &LossConfig,
) -> Result<SweepErrors> {
    let (target, source) = match view {
        View::Master => (&batch.master, &batch.reference),
        View::Reference => (&batch.reference, &batch.master),
    };
    let (b, _, h, w) = target.dims4()?;
    let s = chi_model::correlation::CORRELATION_STRIDE;
    let half = s / 2;
    let cells = |t: &Tensor| -> Result<Tensor> {
        let pooled = t
            .pad_with_zeros(2, half, half)?
            .pad_with_zeros(3, half, half)?
            .avg_pool2d_with_stride((s + 1, s + 1), (s, s))?;
        pooled.narrow(2, 0, h / s)?.narrow(3, 0, w / s)
    };
    let (mut errors, mut shares) = (Vec::with_capacity(levels), Vec::with_capacity(levels));
    for k in 0..levels {
        // step 0 is the point at infinity: no parallax left at a million times f B
        let inverse = crate::sweep::step_inverse_depth(rep.rig(), step, k);
        let depth = if inverse > 0.0 {
            1.0 / inverse
        } else {
            rep.rig().focal_baseline() * 1e6
        };
        let depth = Tensor::full(depth as f32, (b, 1, h, w), target.device())?;
        let (warped, valid) = rep.warp(source, &depth, view)?;
        let pe = photometric_error(target, &warped, cfg)?;
        let share = cells(&valid)?;
        errors.push(cells(&pe.mul(&valid)?)?.div(&(&share + 1e-6)?)?);
        shares.push(share);
    }
    let shares = Tensor::cat(&shares, 1)?;
    let covered = shares.max_keepdim(1)?.gt(0.0)?;
    Ok(SweepErrors {
        errors: Tensor::cat(&errors, 1)?.detach(),
        shares: shares.detach(),
        covered: covered.to_dtype(candle_core::DType::F32)?.detach(),
        step,
    })
}

/// Expected photometric error `sum_k p_k e_k` of the correlation's step distribution `p`
/// (`(B, levels, H/4, W/4)`, [`ChiOutput::sweep_weights`]) under the per-step errors
/// [`sweep_errors`], averaged over the covered cells: its gradient on `p_k` is `e_k`, so every
/// step is scored and the distribution moves towards the step that reproduces the master best
/// wherever it is now (the photometric error of one warped depth only sees its neighbourhood).
pub fn sweep_photometric(
    batch: &Batch,
    rep: &Reprojector,
    weights: &Tensor,
    step: usize,
    cfg: &LossConfig,
) -> Result<Tensor> {
    expected_sweep_error(
        weights,
        &sweep_errors(batch, rep, weights.dim(1)?, step, cfg)?,
    )
}

/// [`sweep_photometric`] of step weights under errors already computed.
fn expected_sweep_error(weights: &Tensor, sweep: &SweepErrors) -> Result<Tensor> {
    let expected = weights
        .mul(&sweep.errors)?
        .sum_keepdim(1)?
        .mul(&sweep.covered)?;
    expected.sum_all()?.div(&(sweep.covered.sum_all()? + 1e-6)?)
}

/// Mean of `|ln depth - ln gt|` over valid ground truth (`valid` in `{0, 1}`).
pub fn log_depth_error(depth: &Tensor, gt: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let gt = gt.clamp(1e-3, f64::INFINITY)?;
    let err = (depth.log()? - gt.log()?)?.abs()?.mul(valid)?;
    err.sum_all()?.div(&(valid.sum_all()? + 1e-6)?)
}

/// The ratio within which the stereo-only depth counts as right for [`confidence_loss`]
/// (the δ < 1.25 of the depth metrics).
pub const CONFIDENT_RATIO: f64 = 1.25;

/// Mean over valid ground truth of `-(t ln c + (1 - t) ln(1 - c))`, `c` the readout's
/// confidence and `t` = 1 where its stereo depth is within [`CONFIDENT_RATIO`] of `gt` (no
/// gradient through `t`).
pub fn confidence_loss(readout: &StereoReadout, gt: &Tensor, valid: &Tensor) -> Result<Tensor> {
    let right = within_ratio(&readout.depth, gt)?;
    binary_cross_entropy(&readout.confidence, &right, valid)
}

/// [`LossConfig::hint_confidence`]: the cross-entropy of the readout's confidence against
/// `t` = 1 where a pixel has a hint and its stereo depth is within [`CONFIDENT_RATIO`] of it,
/// else 0, over the pixels of the view (`view_valid`, its lens circle).
pub fn hint_confidence_loss(
    readout: &StereoReadout,
    hints: &StereoHints,
    view_valid: &Tensor,
) -> Result<Tensor> {
    let right = within_ratio(&readout.depth, &hints.depth)?.mul(&hints.valid)?;
    let weight = view_valid.broadcast_as(right.shape())?.contiguous()?;
    binary_cross_entropy(&readout.confidence, &right, &weight)
}

/// 1 where `depth` (detached) is within [`CONFIDENT_RATIO`] of `reference`, else 0.
fn within_ratio(depth: &Tensor, reference: &Tensor) -> Result<Tensor> {
    let reference = reference.clamp(1e-3, f64::INFINITY)?;
    let log_ratio = (depth.detach().log()? - reference.log()?)?.abs()?;
    log_ratio
        .lt(CONFIDENT_RATIO.ln())?
        .to_dtype(reference.dtype())
}

/// Mean over `weight` (`{0, 1}`) of `-(t ln c + (1 - t) ln(1 - c))`.
fn binary_cross_entropy(c: &Tensor, t: &Tensor, weight: &Tensor) -> Result<Tensor> {
    let c = c.clamp(1e-6, 1.0 - 1e-6)?;
    let not_t = t.affine(-1.0, 1.0)?;
    let bce = (t.mul(&c.log()?)? + not_t.mul(&c.affine(-1.0, 1.0)?.log()?)?)?.neg()?;
    bce.mul(weight)?
        .sum_all()?
        .div(&(weight.sum_all()? + 1e-6)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn the_confidence_loss_is_the_cross_entropy_against_where_the_stereo_depth_is_right() {
        let t = |v: &[f32]| Tensor::from_slice(v, (1, 1, 1, v.len()), &Device::Cpu).unwrap();
        // stereo depths 1.0 and 2.0 m against 1.1 and 1.0 m: right (ratio 1.1), wrong (2);
        // the third pixel has no ground truth and does not count
        let readout = StereoReadout {
            depth: t(&[1.0, 2.0, 5.0]),
            confidence: t(&[0.8, 0.3, 0.01]),
            mono: t(&[1.0, 1.0, 1.0]),
        };
        let loss = confidence_loss(&readout, &t(&[1.1, 1.0, 0.0]), &t(&[1.0, 1.0, 0.0]))
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let expected = -(0.8f32.ln() + 0.7f32.ln()) / 2.0;
        assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
    }

    #[test]
    fn the_hint_confidence_targets_one_where_the_stereo_depth_agrees_with_a_hint_else_zero() {
        let t = |v: &[f32]| Tensor::from_slice(v, (1, 1, 1, v.len()), &Device::Cpu).unwrap();
        // hint 1.1 m and stereo 1.0 m: agree (target 1); hint 1.0 m and stereo 2.0 m: disagree
        // (0); no hint: 0; outside the lens circle: not counted
        let readout = StereoReadout {
            depth: t(&[1.0, 2.0, 3.0, 4.0]),
            confidence: t(&[0.8, 0.3, 0.4, 0.9]),
            mono: t(&[1.0, 1.0, 1.0, 1.0]),
        };
        let hints = StereoHints {
            depth: t(&[1.1, 1.0, 1.0, 1.0]),
            valid: t(&[1.0, 1.0, 0.0, 0.0]),
        };
        let loss = hint_confidence_loss(&readout, &hints, &t(&[1.0, 1.0, 1.0, 0.0]))
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let expected = -(0.8f32.ln() + 0.7f32.ln() + 0.6f32.ln()) / 3.0;
        assert!((loss - expected).abs() < 1e-5, "{loss} vs {expected}");
    }

    #[test]
    fn the_log_depth_error_averages_over_valid_ground_truth_only() {
        let t = |v: &[f32]| Tensor::from_slice(v, (1, 1, 1, v.len()), &Device::Cpu).unwrap();
        // ln 2 and ln(1 / 1.5) on the two valid pixels; the invalid one is far off
        let err = log_depth_error(
            &t(&[2.0, 2.0, 50.0]),
            &t(&[1.0, 3.0, 1.0]),
            &t(&[1.0, 1.0, 0.0]),
        )
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
        let expected = (2f32.ln() + 1.5f32.ln()) / 2.0;
        assert!((err - expected).abs() < 1e-5, "{err} vs {expected}");
    }
}
