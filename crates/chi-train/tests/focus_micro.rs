//! Attention focus of a random-init `micro` model on tiny rendered datasets: one summary per
//! DCR block, every token (pinhole) or the tokens inside the circle (fisheye), entropies
//! normalised to (0, 1].

mod data_support;

use candle_core::Device;
use chi_model::ChiTransformer;
use chi_train::data::StereoData;
use chi_train::focus::attention_focus;
use data_support::{fisheye, pinhole};
use indicatif::ProgressBar;

fn measure(dir: &std::path::Path, frames: usize) -> (usize, Vec<f32>, usize) {
    let cfg = chi_model::presets::micro();
    let model = ChiTransformer::fresh(&cfg, &Device::Cpu).unwrap().0;
    let data = StereoData::open(&[dir.to_path_buf()]).unwrap();
    let blocks =
        attention_focus(&model, &data, frames, &Device::Cpu, &ProgressBar::hidden()).unwrap();
    assert_eq!(blocks.len(), cfg.l_dcr, "one summary per DCR block");
    let (summary, tokens) = &blocks[0];
    assert_eq!(summary.tokens, tokens.len());
    assert!(summary.spearman.abs() <= 1.0 || summary.spearman.is_nan());
    assert!(summary.entropy_textured <= 1.0 + 1e-6 && summary.entropy_textureless <= 1.0 + 1e-6);
    // Attention values are probabilities over the valid keys.
    assert!(summary.uniform > 0.0 && summary.uniform < 1.0);
    let matching = summary
        .matching
        .as_ref()
        .expect("the test rigs shift some matches");
    assert!(matching.shifted > 0 && matching.shifted <= summary.tokens);
    for v in [matching.at_match, matching.at_own_position] {
        assert!(v > 0.0 && v <= 1.0, "{matching:?}");
    }
    let profile = summary
        .around_match
        .as_ref()
        .expect("a profile where matches are shifted");
    let centre = profile.mean[profile.radius][profile.radius];
    assert!(
        (centre - matching.at_match).abs() < 1e-6,
        "{centre} vs {matching:?}"
    );
    (
        tokens.len(),
        tokens.iter().map(|t| t.entropy).collect(),
        cfg.patch_size(),
    )
}

#[test]
fn pinhole_focus_measures_every_token_of_every_frame() {
    let (n, entropy, patch) = measure(&pinhole().dir, 3);
    assert_eq!(n, 3 * (128 / patch) * (64 / patch));
    assert!(
        entropy.iter().all(|&e| e > 0.0 && e <= 1.0 + 1e-6),
        "{entropy:?}"
    );
}

#[test]
fn fisheye_focus_leaves_out_tokens_outside_the_circle() {
    let (n, entropy, patch) = measure(&fisheye().dir, 2);
    let grid = (64 / patch) * (64 / patch);
    assert!(n < 2 * grid && n > grid, "{n} tokens of 2 x {grid}");
    assert!(
        entropy.iter().all(|&e| e > 0.0 && e <= 1.0 + 1e-6),
        "{entropy:?}"
    );
}
