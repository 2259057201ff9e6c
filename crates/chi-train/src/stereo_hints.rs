//! Proxy depths for self-supervised stereo, from the images and the rig alone (no ground truth):
//! a classical matcher inside the loss. Both views are swept over the correlation's inverse
//! depths ([`view_sweep_errors`]), each cell takes its winner-take-all step refined by a
//! parabola through its neighbours, and a pixel keeps its proxy only where the other view's best
//! step at its match agrees (the left-right check of classical stereo). This is the role SGM's
//! output plays in Depth Hints (Watson et al., ICCV 2019) and monoResMatch (Tosi et al., CVPR
//! 2019); here the hints train the blend's depths and its confidence where a photometric loss
//! through one warp cannot reach (the `*hints` weights of [`crate::losses::LossConfig`]).

use candle_core::{DType, Result, Tensor};
use chi_geometry::View;

use crate::data::Batch;
use crate::losses::{view_sweep_errors, LossConfig, SweepErrors};
use crate::reprojection::Reprojector;

/// How far, in sweep steps, the two views' best steps may differ at a match.
pub const LEFT_RIGHT_TOLERANCE: f64 = 1.0;

/// A step counts for the winner-take-all when at least this share of the cell's best-covered
/// step is valid at it (steps whose warp mostly leaves the other image are not candidates).
const USABLE_SHARE: f64 = 0.5;

/// The error given to unusable steps, above any photometric error (those lie in `[0, 1]`).
const UNUSABLE: f64 = 1e3;

/// One view's proxy depths of a batch.
#[derive(Debug, Clone)]
pub struct StereoHints {
    /// `(B, 1, H, W)`: the proxy depth (metres) where `valid`, 1 elsewhere.
    pub depth: Tensor,
    /// `(B, 1, H, W)`: 1 where the pixel's best step is a real minimum inside the sweep and
    /// passes the left-right check, else 0.
    pub valid: Tensor,
}

/// [`StereoHints`] of a batch from its master view's sweep `master` ([`view_sweep_errors`],
/// at least 3 steps; the reference view is swept here the same way); `cfg` gives the
/// photometric error.
pub fn stereo_hints(
    batch: &Batch,
    rep: &Reprojector,
    master: &SweepErrors,
    cfg: &LossConfig,
) -> Result<StereoHints> {
    let [master_steps, reference_steps] = both_pixel_steps(batch, rep, master, cfg)?;
    view_hints(
        rep,
        View::Master,
        master.step,
        &master_steps,
        &reference_steps,
    )
}

/// [`StereoHints`] of both views, master then reference: the reference view's proxy depths
/// from its own sweep, left-right checked against the master's (its unmatched strip is on the
/// right, so it has hints where the master's unmatched left strip has none).
pub fn both_view_hints(
    batch: &Batch,
    rep: &Reprojector,
    master: &SweepErrors,
    cfg: &LossConfig,
) -> Result<[StereoHints; 2]> {
    let [master_steps, reference_steps] = both_pixel_steps(batch, rep, master, cfg)?;
    Ok([
        view_hints(
            rep,
            View::Master,
            master.step,
            &master_steps,
            &reference_steps,
        )?,
        view_hints(
            rep,
            View::Reference,
            master.step,
            &reference_steps,
            &master_steps,
        )?,
    ])
}

/// Both views' [`StereoHints`] of a batch (master, reference; see [`both_view_hints`]), or the
/// master's alone without `both` (see [`stereo_hints`]). A batch with its whole frames
/// ([`Batch::context`], `data.full_frames`) gets them found on those, each view sweeping
/// against the whole other view, and cut to its window: a crop's border pixels whose match
/// leaves the crop but not the frame keep their hints (the whole frame's stride-4 cells need
/// not line up with the crop's: the hints are per pixel either way). Otherwise they come from
/// the batch's own master sweep `master`.
pub fn batch_hints(
    batch: &Batch,
    rep: &Reprojector,
    master: &SweepErrors,
    cfg: &LossConfig,
    both: bool,
) -> Result<Vec<StereoHints>> {
    let find =
        |batch: &Batch, rep: &Reprojector, sweep: &SweepErrors| -> Result<Vec<StereoHints>> {
            Ok(if both {
                both_view_hints(batch, rep, sweep, cfg)?.into()
            } else {
                vec![stereo_hints(batch, rep, sweep, cfg)?]
            })
        };
    let Some(context) = &batch.context else {
        return find(batch, rep, master);
    };
    let full = &context.full;
    let full_rep = Reprojector::shared(&full.rig, full.master.device())?;
    let levels = master.errors.dim(1)?;
    let full_sweep = view_sweep_errors(full, &full_rep, View::Master, levels, master.step, cfg)?;
    find(full, &full_rep, &full_sweep)?
        .into_iter()
        .map(|hint| {
            Ok(StereoHints {
                depth: context.crop(&hint.depth)?,
                valid: context.crop(&hint.valid)?,
            })
        })
        .collect()
}

/// Each pixel's refined best step of a view's sweep and 1 where it is a real minimum
/// ([`best_steps`] of the nearest cell), both `(B, 1, H, W)`.
struct PixelSteps {
    step: Tensor,
    ok: Tensor,
}

/// [`PixelSteps`] of the master's sweep `master` and of the reference view's sweep over the
/// same steps.
fn both_pixel_steps(
    batch: &Batch,
    rep: &Reprojector,
    master: &SweepErrors,
    cfg: &LossConfig,
) -> Result<[PixelSteps; 2]> {
    let levels = master.errors.dim(1)?;
    if levels < 3 {
        candle_core::bail!(
            "stereo hints: a sweep of {levels} steps has no interior step; use at least 3 levels"
        );
    }
    let reference = view_sweep_errors(batch, rep, View::Reference, levels, master.step, cfg)?;
    let (_, _, h, w) = batch.master.dims4()?;
    let at_pixels = |sweep: &SweepErrors| -> Result<PixelSteps> {
        let (step, ok) = best_steps(sweep)?;
        Ok(PixelSteps {
            step: cells_to_pixels(&step, h, w)?,
            ok: cells_to_pixels(&ok, h, w)?,
        })
    };
    Ok([at_pixels(master)?, at_pixels(&reference)?])
}

/// The proxy depths of `view` from its own best steps `own` (sweep steps of `step` px),
/// left-right checked against the other view's best steps `other`.
fn view_hints(
    rep: &Reprojector,
    view: View,
    step: usize,
    own: &PixelSteps,
    other: &PixelSteps,
) -> Result<StereoHints> {
    // inverse depth k step / (f B) of the refined step (> 0 where it is a real minimum)
    let per_step = step as f64 / rep.rig().focal_baseline();
    let depth = own
        .step
        .affine(per_step, 0.0)?
        .clamp(1e-6, f64::INFINITY)?
        .recip()?;
    // the other view's best step and its validity where each pixel's match lands
    let both = Tensor::cat(&[&other.step, &other.ok], 1)?;
    let (at_match, inside) = rep.warp(&both, &depth, view)?;
    // the step the other camera should find there: the same point's depth as it measures it
    // (equal to this view's on a rectified pinhole rig, not on a fisheye or turned one)
    let expected = rep
        .depth_in_source(&depth, view)?
        .clamp(1e-6, f64::INFINITY)?
        .recip()?
        .affine(1.0 / per_step, 0.0)?;
    let agree = (expected - at_match.narrow(1, 0, 1)?)?
        .abs()?
        .le(LEFT_RIGHT_TOLERANCE)?
        .to_dtype(DType::F32)?;
    // bilinear sampling: every pixel of the other view around the match must have had a valid
    // step
    let other_ok = at_match.narrow(1, 1, 1)?.ge(0.999)?.to_dtype(DType::F32)?;
    let valid = own.ok.mul(&agree)?.mul(&inside)?.mul(&other_ok)?;
    let depth = (depth.mul(&valid)? + valid.affine(-1.0, 1.0)?)?;
    Ok(StereoHints {
        depth: depth.detach(),
        valid: valid.detach(),
    })
}

/// Each cell's winner-take-all step over its usable steps, refined by the vertex of the
/// parabola through its two neighbours' errors (at most half a step), `(B, 1, h, w)`; and 1
/// where that step is a real minimum (a valley, not the sweep's first or last step), else 0.
fn best_steps(sweep: &SweepErrors) -> Result<(Tensor, Tensor)> {
    let levels = sweep.errors.dim(1)?;
    let best_share = sweep.shares.max_keepdim(1)?;
    let usable = sweep
        .shares
        .broadcast_ge(&best_share.affine(USABLE_SHARE, 0.0)?)?
        .to_dtype(DType::F32)?
        .broadcast_mul(&best_share.gt(0.0)?.to_dtype(DType::F32)?)?;
    let errors = (sweep.errors.mul(&usable)? + usable.affine(-UNUSABLE, UNUSABLE)?)?;
    let best = errors.argmin_keepdim(1)?;
    let k = best.to_dtype(DType::F32)?;
    let neighbour = |offset: f64| -> Result<Tensor> {
        let index = k
            .affine(1.0, offset)?
            .clamp(0.0, (levels - 1) as f64)?
            .to_dtype(DType::U32)?;
        errors.gather(&index, 1)
    };
    let (before, at, after) = (neighbour(-1.0)?, errors.gather(&best, 1)?, neighbour(1.0)?);
    let curvature = ((&before + &after)? - at.affine(2.0, 0.0)?)?;
    let offset = (&before - &after)?
        .div(&curvature.clamp(1e-6, f64::INFINITY)?.affine(2.0, 0.0)?)?
        .clamp(-0.5, 0.5)?;
    let inside = k.ge(1.0)?.mul(&k.le((levels - 2) as f64)?)?;
    let usable_around = before.lt(UNUSABLE)?.mul(&after.lt(UNUSABLE)?)?;
    let valley = curvature.gt(0.0)?;
    let ok = inside
        .mul(&usable_around)?
        .mul(&valley)?
        .to_dtype(DType::F32)?;
    Ok(((k + offset.mul(&ok)?)?, ok))
}

/// A map on the stride-4 cells `(B, C, h, w)` at the pixels `(B, C, H, W)`: each pixel takes
/// the cell whose centre (pixel `4c`) is nearest.
fn cells_to_pixels(cells: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let s = chi_model::correlation::CORRELATION_STRIDE;
    let half = s / 2;
    let (_, _, ch, cw) = cells.dims4()?;
    // nearest upsampling gives pixel q the cell floor(q / s); shifting by s / 2 gives round
    let up = cells.upsample_nearest2d(ch * s, cw * s)?;
    let up = up
        .narrow(2, half, ch * s - half)?
        .pad_with_same(2, 0, half)?;
    let up = up
        .narrow(3, half, cw * s - half)?
        .pad_with_same(3, 0, half)?;
    up.narrow(2, 0, h.min(ch * s))?
        .pad_with_same(2, 0, h.saturating_sub(ch * s))?
        .narrow(3, 0, w.min(cw * s))?
        .pad_with_same(3, 0, w.saturating_sub(cw * s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn a_pixel_takes_the_cell_whose_centre_is_nearest() {
        // cells centred on pixels 0, 4, 8: pixels 0-1 -> 0, 2-5 -> 1, 6-11 -> 2
        let cells = Tensor::new(&[[[[0f32, 1.0, 2.0]]]], &Device::Cpu).unwrap();
        let px = cells_to_pixels(&cells, 1, 12).unwrap();
        let row: Vec<f32> = px.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(row, [0., 0., 1., 1., 1., 1., 2., 2., 2., 2., 2., 2.]);
    }

    #[test]
    fn the_best_step_is_the_parabola_vertex_of_an_interior_valley_only() {
        // one cell per case; errors over 5 steps (all usable)
        let errors = [
            [0.5f32, 0.3, 0.1, 0.2, 0.5], // vertex at 2 + (0.3 - 0.2) / (2 (0.3 + 0.2 - 0.2))
            [0.1, 0.3, 0.4, 0.5, 0.6],    // minimum at the sweep's first step: not a valley
            [0.6, 0.5, 0.4, 0.3, 0.1],    // minimum at the last step: beyond the sweep
        ];
        let e: Vec<f32> = (0..5)
            .flat_map(|k| errors.iter().map(move |c| c[k]))
            .collect();
        let errors = Tensor::from_vec(e, (1, 5, 1, 3), &Device::Cpu).unwrap();
        let sweep = SweepErrors {
            shares: errors.ones_like().unwrap(),
            covered: Tensor::ones((1, 1, 1, 3), DType::F32, &Device::Cpu).unwrap(),
            errors,
            step: 1,
        };
        let (steps, ok) = best_steps(&sweep).unwrap();
        let steps: Vec<f32> = steps.flatten_all().unwrap().to_vec1().unwrap();
        let ok: Vec<f32> = ok.flatten_all().unwrap().to_vec1().unwrap();
        assert!((steps[0] - (2.0 + 0.1 / 0.6)).abs() < 1e-5, "{steps:?}");
        assert_eq!(ok, [1.0, 0.0, 0.0]);
        assert_eq!(&steps[1..], &[0.0, 4.0]);
    }

    #[test]
    fn steps_whose_warp_leaves_the_other_image_are_not_candidates() {
        // the lowest error (0.0) sits on a step only 20 % valid: the best usable step wins
        let e = [0.4f32, 0.2, 0.1, 0.3, 0.0, 0.5];
        let share = [1f32, 1.0, 1.0, 1.0, 0.2, 0.2];
        let t = |v: &[f32]| Tensor::from_slice(v, (1, 6, 1, 1), &Device::Cpu).unwrap();
        let sweep = SweepErrors {
            errors: t(&e),
            shares: t(&share),
            covered: Tensor::ones((1, 1, 1, 1), DType::F32, &Device::Cpu).unwrap(),
            step: 1,
        };
        let (steps, ok) = best_steps(&sweep).unwrap();
        let step: f32 = steps.flatten_all().unwrap().to_vec1::<f32>().unwrap()[0];
        // vertex of (0.2, 0.1, 0.3) around step 2: 2 + (0.2 - 0.3) / (2 * 0.3)
        assert!((step - (2.0 - 0.1 / 0.6)).abs() < 1e-5, "{step}");
        assert_eq!(ok.flatten_all().unwrap().to_vec1::<f32>().unwrap(), [1.0]);
    }
}
