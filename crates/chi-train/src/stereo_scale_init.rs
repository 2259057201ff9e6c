//! `disparity_head = "blend"`: the depth head's stereo scale starts at the training rig's
//! `ln(patch / (f B))`, so that a match offset of `d` patches reads as the depth
//! `f B / (d patch)` from the first step (Adam would take thousands of steps to learn a scale
//! of e^-4 from zero).

use candle_core::Tensor;
use candle_nn::VarMap;
use chi_geometry::StereoRig;
use chi_model::decoder::head::DepthHead;
use chi_model::ChiConfig;

use crate::train::TrainError;

/// The blend's stereo scale for `cfg` on `rig`: `ln(patch / (f B))`.
pub fn stereo_scale(cfg: &ChiConfig, rig: &StereoRig) -> f64 {
    (cfg.patch_size() as f64 / rig.focal_baseline()).ln()
}

/// Sets `decoder.head.stereo_scale` to [`stereo_scale`] when the config blends the disparity
/// into the head; does nothing otherwise.
pub fn apply_stereo_scale(
    cfg: &ChiConfig,
    varmap: &VarMap,
    rig: &StereoRig,
) -> Result<(), TrainError> {
    if !cfg.blends_disparity() {
        return Ok(());
    }
    // the correlation's sweep follows any rig's epipolar curves in inverse depth; the
    // attention's offset is a disparity only on a rectified rig of like cameras
    if cfg.correlation.is_none() && !rig.is_rectified() {
        return Err(TrainError::Calibration(format!(
            "disparity_head = \"blend\" reads depth as f B / disparity along the rows, which a \
             pair that is not rectified (reference turned by {:?}, centre along {:?} of the \
             master) does not have; use disparity_head = \"add\", the correlation readout or a \
             rectified pair",
            rig.rotation, rig.direction
        )));
    }
    if cfg.correlation.is_none() && !rig.has_like_cameras() {
        return Err(TrainError::Calibration(
            "disparity_head = \"blend\" reads depth as f B / disparity along the rows, which a \
             pair of two different cameras (lens or intrinsics) does not have; use \
             disparity_head = \"add\", the correlation readout or a pair of like cameras"
                .into(),
        ));
    }
    let name = format!("decoder.head.{}", DepthHead::stereo_scale_name());
    let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
    let var = data.get(&name).ok_or_else(|| {
        TrainError::Calibration(format!("the model has no parameter {name} to set"))
    })?;
    let value = Tensor::new(&[stereo_scale(cfg, rig) as f32], var.device())?;
    var.set(&value)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use chi_geometry::Camera;
    use chi_model::config::DisparityHead;

    #[test]
    fn the_blend_starts_at_the_rigs_f_b_and_other_heads_are_left_alone() {
        let rig = StereoRig::new(Camera::pinhole_hfov(64, 32, 90.0).unwrap(), 0.5);
        // 90 degrees over 64 px: f = 32 px, f B = 16 px m
        assert!((rig.focal_baseline() - 16.0).abs() < 1e-9);
        let mut cfg = chi_model::presets::micro();
        (cfg.disparity_to_head, cfg.disparity_head) = (true, DisparityHead::Blend);
        let (_, varmap) = chi_model::init::seeded_model(&cfg, 1, &Device::Cpu).unwrap();
        apply_stereo_scale(&cfg, &varmap, &rig).unwrap();
        let scale = varmap.data().lock().unwrap()["decoder.head.stereo_scale"]
            .as_tensor()
            .to_vec1::<f32>()
            .unwrap()[0];
        let expected = (cfg.patch_size() as f32 / 16.0).ln();
        assert!((scale - expected).abs() < 1e-6, "{scale} vs {expected}");
        // a turned right camera has no f B / disparity
        let turned = rig.with_rotation(chi_geometry::RigRotation {
            toe_in_deg: 2.0,
            pitch_deg: 0.0,
            roll_deg: 0.0,
        });
        let err = apply_stereo_scale(&cfg, &varmap, &turned)
            .unwrap_err()
            .to_string();
        assert!(err.contains("disparity_head = \"add\""), "{err}");
        // nor has a rectified pair of two different cameras (another focal length)
        let unlike = rig.with_reference_camera(Camera::pinhole_hfov(64, 32, 70.0).unwrap());
        let err = apply_stereo_scale(&cfg, &varmap, &unlike)
            .unwrap_err()
            .to_string();
        assert!(err.contains("two different cameras"), "{err}");
        // the correlation readout sweeps inverse depth along the turned rig's curves
        cfg.disparity_head = DisparityHead::Blend;
        cfg.correlation = Some(chi_model::config::CorrelationConfig {
            levels: 4,
            channels: 4,
            step: 4,
            aggregate: 0,
            in_image_share: false,
            cosine: false,
        });
        let (_, with_sweep) = chi_model::init::seeded_model(&cfg, 1, &Device::Cpu).unwrap();
        apply_stereo_scale(&cfg, &with_sweep, &turned).unwrap();
        apply_stereo_scale(&cfg, &with_sweep, &unlike).unwrap();
        cfg.correlation = None;
        cfg.disparity_head = DisparityHead::Add;
        let (_, varmap) = chi_model::init::seeded_model(&cfg, 1, &Device::Cpu).unwrap();
        apply_stereo_scale(&cfg, &varmap, &rig).unwrap();
        assert!(!varmap
            .data()
            .lock()
            .unwrap()
            .contains_key("decoder.head.stereo_scale"));
    }
}
