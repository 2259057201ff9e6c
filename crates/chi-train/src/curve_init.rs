//! `gpca.init = "calibrated"`: the learned GPCA curves start at the training rig's analytic
//! epipolar curves, fitted per query of the training grid by `chi_geometry::curve_fit` in the
//! model's score form; `"calibrated_segment"`: at one-sided bowls over their segments
//! (`curve_fit::fit_segment`).

use candle_nn::VarMap;
use chi_geometry::curve_fit::{fit_query_curves, CurveForm};
use chi_geometry::StereoRig;
use chi_model::config::{GpcaInit, ScoreForm};
use chi_model::{ChiConfig, ChiTransformer};

use crate::train::TrainError;

/// Nearest depth of the fitted curve samples, metres (each curve runs from here to 1e4 m).
pub const NEAR_M: f64 = 0.5;

/// The form `cfg`'s calibrated curves are fitted in: one-sided bowls for
/// `calibrated_segment`, else the model's score form.
pub fn curve_form(cfg: &ChiConfig) -> CurveForm {
    match (cfg.gpca.init, cfg.gpca.score) {
        (GpcaInit::CalibratedSegment, _) => CurveForm::Segment,
        (_, ScoreForm::Conic) => CurveForm::Conic,
        (_, ScoreForm::Quadratic) => CurveForm::Quadratic,
    }
}

/// The fitted curves `v_i` of every query of `cfg`'s training grid (row-major; `None` where a
/// query's curve leaves the image at once, e.g. outside a fisheye's circle).
pub fn calibrated_curves(
    cfg: &ChiConfig,
    rig: &StereoRig,
) -> Result<Vec<Option<[f64; 6]>>, TrainError> {
    let [h, w] = cfg.image_size;
    if (rig.camera.width as usize, rig.camera.height as usize) != (w, h) {
        return Err(TrainError::Calibration(format!(
            "the training images are {}x{} but the model's image_size is {w}x{h}; calibrated \
             curves need full-frame training (no data.crop) at the dataset's size",
            rig.camera.width, rig.camera.height
        )));
    }
    let fits = fit_query_curves(
        rig,
        cfg.patch_size(),
        cfg.train_grid(),
        NEAR_M,
        curve_form(cfg),
    );
    Ok(fits
        .into_iter()
        .map(|f| f.map(|f| f.coefficients))
        .collect())
}

/// Sets every DCR block's learned curves to [`calibrated_curves`] when the config asks for
/// `gpca.init = "calibrated"` or `"calibrated_segment"`; does nothing otherwise.
pub fn apply_calibrated(
    model: &ChiTransformer,
    varmap: &VarMap,
    rig: &StereoRig,
    device: &candle_core::Device,
) -> Result<(), TrainError> {
    let cfg = model.config();
    if !cfg.gpca.init.is_calibrated() {
        return Ok(());
    }
    let curves = calibrated_curves(cfg, rig)?;
    let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
    for ca in model.dcr_blocks().iter().filter_map(|b| b.ca.as_ref()) {
        if let Some((name, value)) = ca.gpca().curve_init(&curves, device)? {
            data[&name].set(&value)?;
        }
    }
    Ok(())
}
