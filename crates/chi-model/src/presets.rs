//! Named configurations: `chit8`, `chit12` (the paper), `small` (CPU experiments) and its
//! monocular baseline `small_mono`, `micro` (tests).

use crate::config::*;
use crate::error::{ModelError, Result};

/// Names accepted by [`preset`].
pub const PRESET_NAMES: [&str; 6] = ["chit8", "chit12", "small", "small8", "small_mono", "micro"];

/// The paper's defaults shared by every preset (heads of the cross-attention and heat).
fn paper_parts() -> (PolarizedConfig, GpcaConfig, HeatConfig) {
    (
        PolarizedConfig {
            variant: PolarVariant::Spectral,
            modes: 2,
            combine: ModeCombine::Project,
            u_init: UInit::Orthogonal,
        },
        GpcaConfig {
            mode: GpcaMode::Rectilinear,
            score: ScoreForm::Quadratic,
            learn_constant: false,
            gate_init: 1.0,
            tau_init: 1.0,
            init: GpcaInit::Rectilinear,
            trainable: true,
        },
        HeatConfig {
            form: HeatForm::Sigmoid {
                offset_init: 0.5,
                temperature_init: 0.1,
            },
            eps: 1e-8,
        },
    )
}

/// A ViT-B/16 hybrid ChiTransformer with `l_sa` SA layers and `l_dcr` DCR blocks on
/// KITTI-sized input (352 x 1216); decoder taps: the three SA outputs at levels
/// `last`, `l_sa + l_dcr - 1 (rounded to an SA level)`, `l_sa - 1`, plus ResNet stages 1, 0.
fn paper(l_sa: usize, l_dcr: usize) -> ChiConfig {
    let (polarized, gpca, heat) = paper_parts();
    let levels = l_sa + 2 * l_dcr;
    let middle = l_sa + 2 * (l_dcr / 2) - 1;
    ChiConfig {
        embed: EmbedConfig::Resnet {
            layers: [3, 4, 9],
            width: 64,
        },
        dim: 768,
        heads: 12,
        mlp_ratio: 4,
        layer_norm_eps: 1e-6,
        l_sa,
        l_dcr,
        towers: Towers::Separate,
        readd_pos_embed: false,
        image_size: [352, 1216],
        polarized,
        gpca,
        heat,
        decoder: DecoderConfig {
            features: 256,
            taps: vec![
                Tap::Level {
                    level: levels - 1,
                    stride: 32,
                },
                Tap::Level {
                    level: middle,
                    stride: 16,
                },
                Tap::Level {
                    level: l_sa - 1,
                    stride: 16,
                },
                Tap::Embed { index: 1 },
                Tap::Embed { index: 0 },
            ],
            head_channels: 32,
            align_corners: true,
        },
        min_depth: 0.1,
        max_depth: 100.0,
        stereo: true,
        match_offset: false,
        disparity_to_head: false,
        disparity_head: DisparityHead::Add,
        match_offset_window: None,
        correlation: None,
    }
}

/// ChiT-8: 4 SA layers + 4 DCR blocks, D = 768, 12 heads, hybrid ResNet-50 (taps at
/// levels 11, 7, 3 as in the paper).
pub fn chit8() -> ChiConfig {
    paper(4, 4)
}

/// ChiT-12: 6 SA layers + 6 DCR blocks (taps at levels 17, 11, 5).
pub fn chit12() -> ChiConfig {
    paper(6, 6)
}

/// The CPU experiment size at 256 x 256: a 4-stage conv stem (stride 16, 16 x 16 tokens),
/// D = 128, 4 heads, MLP ratio 2, 2 SA layers + 2 DCR blocks, 32 fusion features.
///
/// The decoder taps stop at stride 8 (the head's output is upsampled bilinearly), uses 16
/// fusion features, 8 head channels and half-pixel upsampling: at 256 x 256 the full-
/// resolution DPT head alone cost more than the whole encoder. 1.61 M parameters,
/// 1.6 GFLOP per pair (training forward, both views).
///
/// Step times against the authors' PyTorch on the same machine are in
/// `docs/performance.md` (`cargo run --release --example step_time -- small 4 256 256`).
pub fn small() -> ChiConfig {
    let (polarized, gpca, heat) = paper_parts();
    ChiConfig {
        embed: EmbedConfig::Stem {
            widths: vec![16, 32, 64, 128],
        },
        dim: 128,
        heads: 4,
        mlp_ratio: 2,
        layer_norm_eps: 1e-6,
        l_sa: 2,
        l_dcr: 2,
        towers: Towers::Separate,
        readd_pos_embed: false,
        image_size: [256, 256],
        polarized,
        gpca,
        heat,
        decoder: DecoderConfig {
            features: 16,
            taps: vec![
                Tap::Level {
                    level: 5,
                    stride: 32,
                },
                Tap::Level {
                    level: 3,
                    stride: 16,
                },
                Tap::Embed { index: 1 },
            ],
            head_channels: 8,
            align_corners: false,
        },
        min_depth: 0.1,
        max_depth: 100.0,
        stereo: true,
        match_offset: false,
        disparity_to_head: false,
        disparity_head: DisparityHead::Add,
        match_offset_window: None,
        correlation: None,
    }
}

/// The monocular baseline of [`small`] (`stereo = false`: no cross-attention, the DCR
/// blocks keep their SA layers), for issue 4's baseline and monocular pre-training stage.
/// Every parameter name is one of `small`'s, so its checkpoints initialise `small` through
/// [`crate::checkpoint::load_matching`]. In a config file the same is `stereo = false`.
pub fn small_mono() -> ChiConfig {
    ChiConfig {
        stereo: false,
        ..small()
    }
}

/// [`small`] with 8-pixel tokens: a 3-stage conv stem (stride 8), four times as many tokens
/// (24 x 8 at 192 x 64), so that a stereo rig's disparities span several tokens where
/// `small`'s 16-pixel tokens put most matches at the query's own position. The decoder taps
/// move down one octave (strides 16, 8 and the stem's stride-4 map).
pub fn small8() -> ChiConfig {
    let base = small();
    ChiConfig {
        embed: EmbedConfig::Stem {
            widths: vec![16, 32, 128],
        },
        decoder: DecoderConfig {
            taps: vec![
                Tap::Level {
                    level: 5,
                    stride: 16,
                },
                Tap::Level {
                    level: 3,
                    stride: 8,
                },
                Tap::Embed { index: 0 },
            ],
            ..base.decoder
        },
        ..base
    }
}

/// A tiny network for tests: stride-8 stem, D = 16, 2 heads, 1 SA layer + 1 DCR block,
/// learned GPCA coefficients, 32 x 32 images (4 x 4 tokens).
pub fn micro() -> ChiConfig {
    let (polarized, mut gpca, heat) = paper_parts();
    gpca.mode = GpcaMode::Learned;
    ChiConfig {
        embed: EmbedConfig::Stem {
            widths: vec![4, 8, 16],
        },
        dim: 16,
        heads: 2,
        mlp_ratio: 2,
        layer_norm_eps: 1e-6,
        l_sa: 1,
        l_dcr: 1,
        towers: Towers::Separate,
        readd_pos_embed: false,
        image_size: [32, 32],
        polarized,
        gpca,
        heat,
        decoder: DecoderConfig {
            features: 8,
            taps: vec![
                Tap::Level {
                    level: 2,
                    stride: 16,
                },
                Tap::Level {
                    level: 0,
                    stride: 8,
                },
                Tap::Embed { index: 1 },
                Tap::Embed { index: 0 },
            ],
            head_channels: 4,
            align_corners: false,
        },
        min_depth: 0.1,
        max_depth: 100.0,
        stereo: true,
        match_offset: false,
        disparity_to_head: false,
        disparity_head: DisparityHead::Add,
        match_offset_window: None,
        correlation: None,
    }
}

/// Looks a preset up by name (see [`PRESET_NAMES`]).
pub fn preset(name: &str) -> Result<ChiConfig> {
    match name {
        "chit8" => Ok(chit8()),
        "chit12" => Ok(chit12()),
        "small" => Ok(small()),
        "small8" => Ok(small8()),
        "small_mono" => Ok(small_mono()),
        "micro" => Ok(micro()),
        other => Err(ModelError::UnknownPreset(other.to_string())),
    }
}
