//! `ChiConfig`: every architectural switch of the network, saved beside each checkpoint.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// Patch embedding shared by both views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EmbedConfig {
    /// The paper's hybrid ResNet-50: ResNetV2 root + stages of bottlenecks (stride 16),
    /// weight-standardised convs, GroupNorm; taps are stage 1 (1/4) and stage 2 (1/8).
    Resnet {
        /// Bottleneck count per stage, `[3, 4, 9]` in the paper.
        layers: [usize; 3],
        /// Root width; stage `k` outputs `4 * width * 2^k` channels (64 in the paper).
        width: usize,
    },
    /// A light conv stem for CPU runs: one stride-2 3x3 conv + GroupNorm + ReLU per entry
    /// of `widths` (3 entries: stride 8, 4 entries: stride 16); taps at 1/4 and 1/8.
    Stem {
        /// Output channels of each stride-2 stage.
        widths: Vec<usize>,
    },
}

impl EmbedConfig {
    /// Total stride, i.e. the patch size in pixels.
    pub fn patch_size(&self) -> usize {
        match self {
            EmbedConfig::Resnet { .. } => 16,
            EmbedConfig::Stem { widths } => 1 << widths.len(),
        }
    }

    /// Channels of the two decoder taps (at 1/4 and 1/8).
    pub fn tap_channels(&self) -> [usize; 2] {
        match self {
            EmbedConfig::Resnet { width, .. } => [4 * width, 8 * width],
            EmbedConfig::Stem { widths } => [1, 2].map(|i| widths.get(i).copied().unwrap_or(0)),
        }
    }

    /// Channels of the last feature map, projected to the token width.
    pub fn out_channels(&self) -> usize {
        match self {
            EmbedConfig::Resnet { width, .. } => 16 * width,
            EmbedConfig::Stem { widths } => *widths.last().unwrap_or(&0),
        }
    }
}

/// Whether master and reference use one SA stack or two.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Towers {
    /// Two stacks "in parallel" (the paper).
    Separate,
    /// One stack used by both views (the official code).
    Shared,
}

/// How the query/key bilinear form of the cross-attention is parameterised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolarVariant {
    /// `G_i = U^T Lambda_i U` with one orthogonal-ish `U` and `s` diagonals (the paper, "P").
    Spectral,
    /// `s` directly learned `d x d` matrices `G_i`, initialised to the identity (ablation "G").
    Direct,
}

/// How the `s` mode outputs are combined into one retrieved token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModeCombine {
    /// `W cat_i[...]`: a learned `s*d -> d` projection (the paper).
    Project,
    /// Each token takes the output of the mode with the lowest entropy (the official code).
    HardRouting,
}

/// Initialisation of `U`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UInit {
    /// A random orthogonal matrix (the paper); applied by [`crate::ChiTransformer::fresh`].
    Orthogonal,
    /// Xavier uniform (the official code).
    XavierUniform,
}

/// Polarized cross-attention settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolarizedConfig {
    /// Spectral (`U, Lambda_i`) or direct `G_i`.
    pub variant: PolarVariant,
    /// Number of modes `s` (2 in the paper).
    pub modes: usize,
    /// Combination of the modes.
    pub combine: ModeCombine,
    /// Initialisation of `U`.
    pub u_init: UInit,
}

/// Positional prior of the gated positional cross-attention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpcaMode {
    /// One learnable curve `v_i = (1, a, b, c, d, e)` per query patch (fisheye / LEG).
    Learned,
    /// `v = (0,0,0,0,0,1)` frozen: the rectified-stereo prior favouring the query's row.
    Rectilinear,
    /// Attention restricted to the query's row ("P+Linear"): content attention and a
    /// uniform positional term over the row, gated.
    Linear,
    /// Content attention only ("P").
    None,
}

/// Form of the positional score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScoreForm {
    /// `-|tau| q`: a blob or a straight valley (the paper).
    Quadratic,
    /// `-|tau| q^2`: a valley along the conic `q = 0`, which can follow a curved epipolar line.
    Conic,
}

/// How the depth head uses the last DCR block's log disparity (`disparity_head`, with
/// [`ChiConfig::disparity_to_head`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisparityHead {
    /// Added to the head's logit through one learned weight per mode.
    #[default]
    Add,
    /// The stereo inverse depth `exp(ln disparity + scale)` (slope fixed at 1, the scale
    /// starting at the training rig's `ln(patch / (f B))`) blended in log inverse depth with
    /// the head's monocular one through a per-pixel confidence: `ln(1/z) = (1 - c) ln(1/z_mono)
    /// + c ln(1/z_stereo)`, `c = sigmoid(conv(head features) + w . peak mass)`. A noisy
    /// disparity lowers `c` where it is noisy instead of flattening the slope everywhere.
    Blend,
}

/// Where the learned curves start (`gpca.init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpcaInit {
    /// The rectified prior `v = (1, 0, 0, 0, 0, 1)`: every query favours its row.
    #[default]
    Rectilinear,
    /// The analytic epipolar curves of the training data's rig, fitted per query
    /// (`chi_geometry::curve_fit`); set by training from the dataset's calibration, the
    /// model itself starts rectilinear.
    Calibrated,
    /// One-sided calibrated curves: a bowl over each query's analytic epipolar segment, from
    /// the near limit to infinity, `q <= 1` on a thin ellipse around it
    /// (`chi_geometry::curve_fit::fit_segment`), so the positional attention stays on the
    /// segment and off the curve's continuation beyond the point at infinity (not in the paper).
    CalibratedSegment,
    /// No positional preference, `v = (1, 0, 0, 0, 0, 0)` (uniform positional attention).
    Zero,
}

impl GpcaInit {
    /// Whether training sets the curves from the dataset's rig (`calibrated`,
    /// `calibrated_segment`).
    pub fn is_calibrated(self) -> bool {
        matches!(self, Self::Calibrated | Self::CalibratedSegment)
    }
}

fn trainable_default() -> bool {
    true
}

/// Gated positional cross-attention settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GpcaConfig {
    /// Prior mode.
    pub mode: GpcaMode,
    /// Score form.
    pub score: ScoreForm,
    /// Learn the constant term of `v_i` too (`false`: fixed to 1 as in the paper). In the
    /// quadratic form the constant shifts a whole softmax row and has no effect; in the
    /// conic form it decides whether the curve `q = 0` can pass through the query itself.
    pub learn_constant: bool,
    /// Initial gate logit `lambda` (1 in the paper).
    pub gate_init: f64,
    /// Initial `tau` (1 in the official code).
    pub tau_init: f64,
    /// Where the learned curves start (mode `learned`).
    #[serde(default)]
    pub init: GpcaInit,
    /// Whether the learned curves train (`false`: frozen at their start, e.g. calibrated).
    #[serde(default = "trainable_default")]
    pub trainable: bool,
}

/// Clamping function of `Heat = 1 - g(H)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum HeatForm {
    /// The paper: `g = sigmoid((H / ln N_k - c) / |t|)`, `c` and `t` learnable, on the entropy
    /// normalised by its maximum so that the init does not depend on the token count.
    Sigmoid {
        /// Initial offset `c`.
        offset_init: f64,
        /// Initial temperature `t`.
        temperature_init: f64,
    },
    /// The official code: `Heat = 2 - 2 sigmoid(h H)`, `h` learnable.
    Official {
        /// Initial `h` (0.1 in the official code).
        h_init: f64,
    },
}

/// Heat settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeatConfig {
    /// Clamping function.
    pub form: HeatForm,
    /// `eps` inside `log(p + eps)`.
    pub eps: f64,
}

/// One input of the decoder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Tap {
    /// A patch-embedding feature map: index 0 is at stride 4, index 1 at stride 8.
    Embed {
        /// 0 or 1.
        index: usize,
    },
    /// Tokens after attention level `level` (master levels: `0..l_sa` SA layers, then per
    /// DCR block `j` the CA at `l_sa + 2j` and the SA at `l_sa + 2j + 1`; the reference view
    /// keeps its tokens unchanged at CA levels), reassembled at output stride `stride`.
    Level {
        /// Attention level.
        level: usize,
        /// Output stride in pixels (a power of two).
        stride: usize,
    },
}

impl Tap {
    /// Output stride of the tap in pixels.
    pub fn stride(&self) -> usize {
        match self {
            Tap::Embed { index } => 4 << index,
            Tap::Level { stride, .. } => *stride,
        }
    }
}

/// DPT-style decoder settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecoderConfig {
    /// Feature width of the fusion path (256 in DPT).
    pub features: usize,
    /// Taps ordered coarse to fine; consecutive strides halve or stay. With the last at
    /// stride 4 (DPT) the head ends at full resolution; with a coarser last tap the head's
    /// output is upsampled bilinearly (x2 steps) to full resolution.
    pub taps: Vec<Tap>,
    /// Channels of the penultimate head layer (32 in DPT).
    pub head_channels: usize,
    /// Bilinear x2 upsampling with `align_corners = true` (DPT / official) or half-pixel
    /// centres (`false`, cheaper backward on the CPU).
    pub align_corners: bool,
}

/// The whole network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChiConfig {
    /// Patch embedding.
    pub embed: EmbedConfig,
    /// Token width `D` (also `d` of the cross-attention).
    pub dim: usize,
    /// Heads of the self-attention layers.
    pub heads: usize,
    /// MLP hidden width = `mlp_ratio * dim` (SA MLPs and the blending MLP).
    pub mlp_ratio: usize,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
    /// Number of plain SA layers before the DCR blocks (`l_SA`).
    pub l_sa: usize,
    /// Number of DCR blocks (`l_DCR`).
    pub l_dcr: usize,
    /// Separate (paper) or shared (official) SA stacks.
    pub towers: Towers,
    /// Re-add the positional embedding before every SA layer of the DCR blocks (official).
    pub readd_pos_embed: bool,
    /// Image size `[H, W]` the positional embedding and the GPCA coefficients are laid out
    /// for; other sizes divisible by the patch size resize them bilinearly.
    pub image_size: [usize; 2],
    /// Polarized attention.
    pub polarized: PolarizedConfig,
    /// Learnable epipolar geometry.
    pub gpca: GpcaConfig,
    /// Heat.
    pub heat: HeatConfig,
    /// Decoder.
    pub decoder: DecoderConfig,
    /// Smallest predicted depth (metres).
    pub min_depth: f64,
    /// Largest predicted depth (metres).
    pub max_depth: f64,
    /// Stereo (`true`, the paper) or the monocular baseline (`false`: the DCR blocks keep
    /// only their SA layers, the master path never reads the reference view, no
    /// cross-attention parameters exist and `last_heat` is all ones). Parameter names are
    /// the stereo model's minus `dcr.{j}.ca.*`, so a monocular checkpoint initialises a
    /// stereo model through [`crate::checkpoint::load_matching`]. Absent in a config file:
    /// `true`.
    #[serde(default = "stereo_default")]
    pub stereo: bool,
    /// Feed each query's attention-weighted key offset `sum_k a_ik (dx_k, dy_k)` (patches, per
    /// mode) to the DCR blend MLP next to `[t, t']`: the disparity the cross-attention found, as
    /// a number (not in the paper; `false` there).
    #[serde(default)]
    pub match_offset: bool,
    /// Add the last DCR block's log disparity (per mode `ln |sum_k a_ik (dx_ik, dy_ik)|`,
    /// softened at 1/16 patch, [`crate::dcr_block::log_disparity`]) to the depth head's logit
    /// through one weight per mode (`decoder.head.disparity`, starting at 1 / modes): the head
    /// predicts inverse depth in log space, so for a rectified pinhole rig a weight sum of 1
    /// is `depth = f B / disparity` up to a constant the head's bias absorbs. The reference
    /// view's decoding gets no disparity (it has no cross-attention). Needs `stereo`; not in the
    /// paper (`false` there).
    #[serde(default)]
    pub disparity_to_head: bool,
    /// How the head uses the disparity ([`DisparityHead`]); absent: `add`.
    #[serde(default)]
    pub disparity_head: DisparityHead,
    /// Read [`Self::match_offset`] and [`Self::disparity_to_head`] only within this many tokens
    /// of each query's attention peak, renormalised there (a windowed soft argmax; the whole
    /// attention pulls a plain soft argmax towards its spread); absent: all keys.
    #[serde(default)]
    pub match_offset_window: Option<usize>,
    /// Read the depth head's stereo cue (with [`Self::disparity_to_head`]) from a stride-4
    /// plane-sweep correlation of the stem features along the rig's epipolar curves
    /// ([`crate::correlation`]) instead of the last DCR block's attention: one mode, any rig
    /// (the forward needs the rig's [`crate::correlation::SweepGrid`]); absent: the attention
    /// (not in the paper).
    #[serde(default)]
    pub correlation: Option<CorrelationConfig>,
}

/// The correlation readout's size ([`ChiConfig::correlation`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrelationConfig {
    /// Inverse-depth steps compared, `k * step / (f B)` for `k < levels` (a rectified pinhole
    /// rig's disparities 0 to `step (levels - 1)` px).
    pub levels: usize,
    /// Channels of the shared feature projection.
    pub channels: usize,
    /// Pixels of disparity (`f B` times inverse depth) between steps; the default, 4, is one
    /// stride-4 cell, smaller steps sample between cells (a rig of small `f B`, e.g. fisheye).
    #[serde(default = "correlation_step_default")]
    pub step: usize,
    /// Residual blocks of cost aggregation over the volume before the softmax (each `cost +
    /// conv(relu(conv(cost)))`, 3x3 convolutions with the steps as channels, the second
    /// starting at zero; as in DispNetC's or GC-Net's volume processing); 0, the default, reads
    /// the raw cost.
    #[serde(default)]
    pub aggregate: usize,
    /// The blend's confidence also reads each cell's in-image share, the fraction of its steps
    /// that land inside the reference image (`decoder.head.in_image_share`, a weight starting
    /// at 0): near the border a match leaves the reference for most depths, where the mono
    /// branch should decide. Needs `disparity_head = "blend"`; off by default (not in the paper).
    #[serde(default)]
    pub in_image_share: bool,
    /// Cosine cost: both views' projected features are scaled to unit length over the
    /// channels and the cost is their dot product times a learned scale
    /// (`correlation.scale`, starting at [`crate::correlation::COSINE_SCALE_INIT`]), so its
    /// sharpness no longer shrinks with the projection's weights (the raw cost is bilinear in
    /// them: weights shrinking towards 0 flatten the volume, a stationary point). Off by
    /// default (the raw `<f_m, f_r> / sqrt(channels)`; not in the paper).
    #[serde(default)]
    pub cosine: bool,
}

fn correlation_step_default() -> usize {
    crate::correlation::CORRELATION_STRIDE
}

fn stereo_default() -> bool {
    true
}

fn bad(msg: impl Into<String>) -> ModelError {
    ModelError::Config(msg.into())
}

impl ChiConfig {
    /// Patch size in pixels.
    pub fn patch_size(&self) -> usize {
        self.embed.patch_size()
    }

    /// Number of attention levels of the master path (`l_sa + 2 l_dcr`).
    pub fn levels(&self) -> usize {
        self.l_sa + 2 * self.l_dcr
    }

    /// Token grid `(rows, cols)` of the training image size.
    pub fn train_grid(&self) -> (usize, usize) {
        let p = self.patch_size();
        (self.image_size[0] / p, self.image_size[1] / p)
    }

    /// Largest stride an input must be divisible by.
    pub fn input_multiple(&self) -> usize {
        self.decoder
            .taps
            .iter()
            .map(Tap::stride)
            .chain(std::iter::once(self.patch_size()))
            .max()
            .unwrap_or(1)
    }

    /// Whether the depth head blends a stereo-only depth with its monocular one
    /// (`disparity_to_head` with `disparity_head = "blend"`).
    pub fn blends_disparity(&self) -> bool {
        self.disparity_to_head && self.disparity_head == DisparityHead::Blend
    }

    /// Whether the forward pass sweeps a correlation volume (`correlation` with
    /// `disparity_to_head`): [`crate::ChiOutput::sweep_weights`] is then present.
    pub fn sweeps_correlation(&self) -> bool {
        self.disparity_to_head && self.correlation.is_some()
    }

    /// Modes of the depth head's stereo cue: one for the correlation readout, else the
    /// attention's polarized modes.
    pub fn stereo_cue_modes(&self) -> usize {
        match self.correlation {
            Some(_) => 1,
            None => self.polarized.modes,
        }
    }

    /// Checks every field for consistency; the error names the offending field.
    pub fn validate(&self) -> Result<()> {
        match &self.embed {
            EmbedConfig::Resnet { layers, width } => {
                if layers.contains(&0) || *width == 0 || width % 8 != 0 {
                    return Err(bad(
                        "embed.resnet: layers must be >= 1 and width a multiple of 8",
                    ));
                }
            }
            EmbedConfig::Stem { widths } => {
                if !(3..=4).contains(&widths.len()) || widths.iter().any(|&w| w == 0 || w % 4 != 0)
                {
                    return Err(bad(
                        "embed.stem.widths: need 3 or 4 entries, each a positive multiple of 4",
                    ));
                }
            }
        }
        if self.dim == 0 || self.heads == 0 || !self.dim.is_multiple_of(self.heads) {
            return Err(bad("dim must be a positive multiple of heads"));
        }
        if self.mlp_ratio == 0 {
            return Err(bad("mlp_ratio must be positive"));
        }
        let g = &self.gpca;
        if g.mode != GpcaMode::Learned && (g.init != GpcaInit::Rectilinear || !g.trainable) {
            return Err(bad(
                "gpca.init and gpca.trainable apply to mode = \"learned\" only",
            ));
        }
        if g.init.is_calibrated() && g.score == ScoreForm::Conic && !g.learn_constant {
            return Err(bad(
                "gpca.init = \"calibrated\" or \"calibrated_segment\" with score = \"conic\" needs \
                 learn_constant = true (the calibrated curves set the constant: q = 0 at the \
                 query's own position on the curve, q > 0 there under a segment's bowl)",
            ));
        }
        if self.l_dcr == 0 {
            return Err(bad("l_dcr must be at least 1"));
        }
        if self.disparity_to_head && !self.stereo {
            return Err(bad(
                "disparity_to_head needs stereo = true (the monocular model has no cross-attention)",
            ));
        }
        if self.disparity_head != DisparityHead::Add && !self.disparity_to_head {
            return Err(bad(
                "disparity_head applies with disparity_to_head = true only (there is no disparity \
                 in the head to blend)",
            ));
        }
        if let Some(c) = &self.correlation {
            if !self.disparity_to_head {
                return Err(bad(
                    "correlation applies with disparity_to_head = true only (it is the depth \
                     head's stereo cue)",
                ));
            }
            if c.levels < 2 || c.channels == 0 || c.step == 0 || self.embed.tap_channels()[0] == 0 {
                return Err(bad(
                    "correlation: levels >= 2, channels >= 1 and step >= 1, on an embedding \
                     with a stride-4 tap",
                ));
            }
            if c.in_image_share && self.disparity_head != DisparityHead::Blend {
                return Err(bad(
                    "correlation.in_image_share feeds the blend's confidence: set \
                     disparity_head = \"blend\" or leave in_image_share off",
                ));
            }
        }
        if self
            .image_size
            .iter()
            .any(|&s| s == 0 || s % self.input_multiple() != 0)
        {
            return Err(bad(format!(
                "image_size {:?} must be divisible by {}",
                self.image_size,
                self.input_multiple()
            )));
        }
        if self.polarized.modes == 0 {
            return Err(bad("polarized.modes must be at least 1"));
        }
        if self.heat.eps <= 0.0 {
            return Err(bad("heat.eps must be positive"));
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth) {
            return Err(bad("need 0 < min_depth < max_depth"));
        }
        let taps = &self.decoder.taps;
        if self.decoder.features < 2 || self.decoder.head_channels == 0 || taps.is_empty() {
            return Err(bad(
                "decoder: features >= 2, head_channels >= 1, at least one tap",
            ));
        }
        for tap in taps {
            match *tap {
                Tap::Embed { index } if index > 1 => {
                    return Err(bad("decoder.taps: embed index must be 0 or 1"));
                }
                Tap::Level { level, stride } => {
                    if level >= self.levels() {
                        return Err(bad(format!(
                            "decoder.taps: level {level} >= {} levels",
                            self.levels()
                        )));
                    }
                    if !stride.is_power_of_two() || stride < 2 {
                        return Err(bad(format!("decoder.taps: bad stride {stride}")));
                    }
                }
                Tap::Embed { .. } => {}
            }
        }
        for pair in taps.windows(2) {
            let (a, b) = (pair[0].stride(), pair[1].stride());
            if a != b && a != 2 * b {
                return Err(bad(
                    "decoder.taps: strides must stay or halve from tap to tap",
                ));
            }
        }
        if taps.last().is_none_or(|t| t.stride() < 4) {
            return Err(bad(
                "decoder.taps: the last tap must be at stride 4 or coarser",
            ));
        }
        Ok(())
    }
}
