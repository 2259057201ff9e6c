//! The fisheye attention key mask is one function: training batches (full and cropped),
//! evaluation (the data's rig) and inspection (the dataset manifest's rig) give the same
//! token mask, and it agrees with the rendered `mask.png` at every patch centre.

mod data_support;

use candle_core::{Device, Tensor};
use chi_dataset::Dataset;
use chi_geometry::StereoRig;
use chi_model::ChiTransformer;
use chi_train::data::{mask_flags, DataConfig, StereoData};
use chi_train::key_mask::key_mask;
use data_support::{fisheye, kannala_brandt, Rendered};

fn flags(mask: Option<Tensor>) -> Vec<bool> {
    mask_flags(&mask.expect("a fisheye rig has a key mask")).unwrap()
}

fn model() -> ChiTransformer {
    let cfg = chi_model::presets::preset("micro").unwrap();
    ChiTransformer::fresh(&cfg, &Device::Cpu).unwrap().0
}

/// Asserts that each token's flag in `mask` (batch item 0) agrees with the pixel mask
/// `valid` `(H, W)` at the patch centre: valid when the 2x2 central pixels all are, invalid
/// when none is. Returns how many tokens were decided that way (valid, invalid).
fn agrees_with_pixels(
    tokens: &[bool],
    valid: &[bool],
    rig: &StereoRig,
    patch: usize,
) -> (usize, usize) {
    let (w, h) = (rig.camera.width as usize, rig.camera.height as usize);
    let cols = w / patch;
    assert_eq!(tokens.len(), (h / patch) * cols);
    let mut decided = (0, 0);
    for (k, &token) in tokens.iter().enumerate() {
        let (r0, c0) = (
            (k / cols) * patch + patch / 2 - 1,
            (k % cols) * patch + patch / 2 - 1,
        );
        let centre =
            [(r0, c0), (r0, c0 + 1), (r0 + 1, c0), (r0 + 1, c0 + 1)].map(|(r, c)| valid[r * w + c]);
        if centre.iter().all(|&v| v) {
            assert!(
                token,
                "token {k}: its patch centre is inside mask.png but the key is masked"
            );
            decided.0 += 1;
        } else if centre.iter().all(|&v| !v) {
            assert!(
                !token,
                "token {k}: its patch centre is outside mask.png but the key is valid"
            );
            decided.1 += 1;
        }
    }
    decided
}

fn check(rendered: &Rendered) {
    let model = model();
    let patch = model.config().patch_size();
    let dev = Device::Cpu;
    let data = StereoData::open(std::slice::from_ref(&rendered.dir)).unwrap();
    let dataset = Dataset::open(&rendered.dir).unwrap();
    let cfg = |crop| DataConfig {
        train: vec![],
        val: vec![],
        test: vec![],
        crop,
        flip: false,
        color_jitter: 0.0,
        batch_size: 1,
        crop_placement: Default::default(),
        full_frames: false,
        pair: None,
    };
    let full = data.train_batch(&cfg(None), 3, 0, &dev).unwrap();
    let train = flags(key_mask(&model, &full.rig, 1, &dev).unwrap());
    let eval = flags(key_mask(&model, data.rig(), 1, &dev).unwrap());
    let inspect = flags(key_mask(&model, &dataset.rig, 1, &dev).unwrap());
    assert_eq!(train, eval, "training and evaluation masks differ");
    assert_eq!(train, inspect, "training and inspection masks differ");
    let frame = dataset
        .manifest
        .frames
        .iter()
        .find(|f| f.id == full.frames[0].1);
    let frame = frame.expect("the batch's frame");
    let mask_png: Vec<bool> = dataset
        .read_view(frame, chi_geometry::View::Master)
        .unwrap()
        .mask
        .iter()
        .map(|&m| m == 255)
        .collect();
    let (inside, outside) = agrees_with_pixels(&train, &mask_png, &full.rig, patch);
    assert!(
        inside > 0 && outside > 0,
        "the circle cuts the grid: {inside} in, {outside} out"
    );
    // a cropped batch: the circle moves with the principal point, and the batch's own
    // ground-truth validity (mask.png and depth) agrees with its key mask
    let cam = &full.rig.camera;
    let crop = [cam.height as usize - 16, cam.width as usize - 16];
    for step in 0..4 {
        let batch = data.train_batch(&cfg(Some(crop)), 7, step, &dev).unwrap();
        let tokens = flags(key_mask(&model, &batch.rig, 1, &dev).unwrap());
        let valid = mask_flags(&batch.gt_valid).unwrap();
        agrees_with_pixels(&tokens, &valid, &batch.rig, patch);
    }
}

#[test]
fn equidistant_key_masks_of_training_eval_and_inspect_agree_with_mask_png() {
    check(fisheye());
}

#[test]
fn kannala_brandt_key_masks_of_training_eval_and_inspect_agree_with_mask_png() {
    check(kannala_brandt());
}
