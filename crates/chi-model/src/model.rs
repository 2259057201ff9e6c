//! The ChiTransformer: shared patch embedding, SA towers, DCR blocks, shared decoder.

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};

use crate::config::{ChiConfig, Tap, Towers};
use crate::correlation::{Correlation, SweepGrid};
use crate::dcr_block::{CaTrace, CrossAttention, DcrBlock};
use crate::decoder::head::StereoReadout;
use crate::decoder::Decoder;
use crate::embed::PatchEmbed;
use crate::error::{ModelError, Result};
use crate::tokens::Tokens;
use crate::vit_layer::SaBlock;
use chi_nn::softmax::mask_to_bias;

/// Name prefix of the patch-embedding parameters (the paper trains them at lr 1e-5, the
/// rest at 1e-4).
pub const EMBED_PREFIX: &str = "embed.";

/// Depth predictions of one forward pass.
#[derive(Debug, Clone)]
pub struct ChiOutput {
    /// Master-view depth `(B, 1, H, W)` in metres, within `(min_depth, max_depth)`.
    pub master_depth: Tensor,
    /// Reference-view depth `(B, 1, H, W)` through the shared decoder from the reference
    /// view's own SA path; `None` for master-only inference.
    pub reference_depth: Option<Tensor>,
    /// Heat of the last DCR block on the token grid `(B, 1, H/P, W/P)`, in `(0, 1]`; the
    /// paper upsamples it to the image as a loss mask (see [`chi_nn::resize::resize_bilinear`]).
    /// All ones (a constant) in the monocular model.
    pub last_heat: Tensor,
    /// The master view's [`StereoReadout`] with `disparity_head = "blend"`, else `None`.
    pub master_readout: Option<StereoReadout>,
    /// The correlation's step weights of each master stride-4 cell, `(B, levels, H/4, W/4)`
    /// (a distribution over the sweep's inverse depths: [`Correlation::weights`]) with
    /// [`ChiConfig::sweeps_correlation`], else `None`.
    pub sweep_weights: Option<Tensor>,
}

/// Options of [`ChiTransformer::forward_with`].
#[derive(Debug, Clone, Copy, Default)]
pub struct ForwardOptions<'a> {
    /// Validity `(B, N)` in `{0, 1}` of each reference patch as a key (circular fisheye
    /// masks: see [`crate::tokens::key_validity`]); `None`: all keys valid.
    pub key_valid: Option<&'a Tensor>,
    /// Predict depth for the reference view too (training).
    pub both_views: bool,
    /// Where each master cell's inverse-depth steps land in the reference view, from the rig
    /// (`chi_train::sweep`); needed by a model with [`ChiConfig::correlation`], unused
    /// otherwise.
    pub sweep: Option<&'a SweepGrid>,
}

/// The two optimiser parameter groups.
#[derive(Debug, Clone, Default)]
pub struct ParamGroups {
    /// Patch-embedding variables (names starting with [`EMBED_PREFIX`]).
    pub embed: Vec<Var>,
    /// Everything else.
    pub rest: Vec<Var>,
}

impl ParamGroups {
    /// Splits the variables of `varmap` by name prefix.
    pub fn split(varmap: &VarMap) -> Self {
        let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let mut groups = Self::default();
        for name in names {
            let var = data[name].clone();
            if name.starts_with(EMBED_PREFIX) {
                groups.embed.push(var);
            } else {
                groups.rest.push(var);
            }
        }
        groups
    }
}

/// Internal result of the encoder + decoder.
pub(crate) struct Run {
    pub output: ChiOutput,
    pub traces: Vec<CaTrace>,
    pub grid: (usize, usize),
}

/// ChiTransformer (Su & Ji, CVPR 2022).
///
/// Inputs are NCHW f32 images in `[0, 1]`; the model maps them to `[-1, 1]` (`2x - 1`, DPT's
/// normalisation) itself. Height and width must be divisible by
/// [`ChiConfig::input_multiple`].
#[derive(Debug, Clone)]
pub struct ChiTransformer {
    cfg: ChiConfig,
    embed: PatchEmbed,
    tokens: Tokens,
    master_sa: Vec<SaBlock>,
    reference_sa: Vec<SaBlock>,
    dcr: Vec<DcrBlock>,
    decoder: Decoder,
    correlation: Option<Correlation>,
    tapped: Vec<bool>,
}

/// SA layers of both towers: the same weights (`prefix_shared`) or two sets.
fn tower_pair(
    cfg: &ChiConfig,
    vb: &VarBuilder,
    shared: &str,
    separate: [&str; 2],
) -> candle_core::Result<(SaBlock, SaBlock)> {
    let make = |name: &str| {
        SaBlock::new(
            cfg.dim,
            cfg.heads,
            cfg.mlp_ratio,
            cfg.layer_norm_eps,
            vb.pp(name),
        )
    };
    match cfg.towers {
        Towers::Shared => {
            let b = make(shared)?;
            Ok((b.clone(), b))
        }
        Towers::Separate => Ok((make(separate[0])?, make(separate[1])?)),
    }
}

impl ChiTransformer {
    /// Builds the model; parameter names: `embed.*`, `tokens.*`, `master.sa.{i}` and
    /// `reference.sa.{i}` (or `tower.sa.{i}` with shared towers), `dcr.{j}.ca.*`,
    /// `dcr.{j}.master_sa`/`dcr.{j}.reference_sa` (or `dcr.{j}.sa`), `decoder.*` (and
    /// `correlation.*` with [`ChiConfig::correlation`]); the
    /// monocular model (`cfg.stereo = false`) has no `dcr.{j}.ca.*`.
    /// Use [`ChiTransformer::fresh`] for training from scratch (orthogonal `U`).
    pub fn new(cfg: &ChiConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let embed = PatchEmbed::new(&cfg.embed, cfg.dim, vb.pp("embed"))?;
        let tokens = Tokens::new(cfg.dim, cfg.train_grid(), vb.pp("tokens"))?;
        let mut master_sa = Vec::with_capacity(cfg.l_sa);
        let mut reference_sa = Vec::with_capacity(cfg.l_sa);
        for i in 0..cfg.l_sa {
            let (m, r) = tower_pair(
                cfg,
                &vb,
                &format!("tower.sa.{i}"),
                [&format!("master.sa.{i}"), &format!("reference.sa.{i}")],
            )?;
            master_sa.push(m);
            reference_sa.push(r);
        }
        let dcr = (0..cfg.l_dcr)
            .map(|j| {
                let vbj = vb.pp("dcr").pp(j);
                let ca = cfg
                    .stereo
                    .then(|| CrossAttention::new(cfg, vbj.pp("ca")))
                    .transpose()?;
                let (master_sa, reference_sa) =
                    tower_pair(cfg, &vbj, "sa", ["master_sa", "reference_sa"])?;
                Ok(DcrBlock {
                    ca,
                    master_sa,
                    reference_sa,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let decoder = Decoder::new(cfg, vb.pp("decoder"))?;
        let correlation = cfg
            .correlation
            .as_ref()
            .map(|c| Correlation::new(cfg, c, vb.pp("correlation")))
            .transpose()?;
        let mut tapped = vec![false; cfg.levels()];
        for tap in &cfg.decoder.taps {
            if let Tap::Level { level, .. } = *tap {
                tapped[level] = true;
            }
        }
        Ok(Self {
            cfg: cfg.clone(),
            embed,
            tokens,
            master_sa,
            reference_sa,
            dcr,
            decoder,
            correlation,
            tapped,
        })
    }

    /// A freshly initialised model and its `VarMap` (f32), with the initialisations a
    /// `VarBuilder` hint cannot express applied: orthogonal `U` (or identity `G_i`).
    pub fn fresh(cfg: &ChiConfig, dev: &Device) -> Result<(Self, VarMap)> {
        let mut varmap = VarMap::new();
        let model = Self::new(cfg, VarBuilder::from_varmap(&varmap, DType::F32, dev))?;
        for ca in model.dcr.iter().filter_map(|b| b.ca.as_ref()) {
            if let Some((name, value)) = ca.polar().custom_init(dev)? {
                varmap.set_one(name, value)?;
            }
        }
        Ok((model, varmap))
    }

    /// A copy for inference that shares the weights of `varmap` without tracking
    /// gradients, so intermediate tensors are freed as the forward proceeds (a model built
    /// on a `VarMap` keeps the whole graph alive until its outputs are dropped).
    pub fn frozen(cfg: &ChiConfig, varmap: &VarMap, dev: &Device) -> Result<Self> {
        let tensors = varmap
            .data()
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(name, var)| (name.clone(), var.as_tensor().detach()))
            .collect();
        Self::new(cfg, VarBuilder::from_tensors(tensors, DType::F32, dev))
    }

    /// The configuration.
    pub fn config(&self) -> &ChiConfig {
        &self.cfg
    }

    /// The DCR blocks (for regularisers and introspection).
    pub fn dcr_blocks(&self) -> &[DcrBlock] {
        &self.dcr
    }

    /// Training forward: depth for both views and the last heat map (a model with
    /// [`ChiConfig::correlation`] needs [`Self::forward_with`] and a sweep grid). In the monocular model
    /// (`stereo = false`) each view's depth depends on that view alone.
    pub fn forward(&self, master: &Tensor, reference: &Tensor) -> Result<ChiOutput> {
        let opts = ForwardOptions {
            both_views: true,
            ..Default::default()
        };
        self.forward_with(master, reference, &opts)
    }

    /// Inference forward: master depth only (the last reference SA layer and the reference
    /// decoding are skipped).
    pub fn forward_master_only(&self, master: &Tensor, reference: &Tensor) -> Result<ChiOutput> {
        self.forward_with(master, reference, &ForwardOptions::default())
    }

    /// Forward with explicit options (key validity mask, one or both views).
    pub fn forward_with(
        &self,
        master: &Tensor,
        reference: &Tensor,
        opts: &ForwardOptions,
    ) -> Result<ChiOutput> {
        Ok(self.run(master, reference, opts)?.output)
    }

    /// Forward with the cross-attention trace of every DCR block (none in the monocular
    /// model), for losses on the attention itself.
    pub fn forward_traced(
        &self,
        master: &Tensor,
        reference: &Tensor,
        opts: &ForwardOptions,
    ) -> Result<(ChiOutput, Vec<CaTrace>)> {
        let run = self.run(master, reference, opts)?;
        Ok((run.output, run.traces))
    }

    /// Checks the inputs and returns the batch size.
    fn check_inputs(
        &self,
        master: &Tensor,
        reference: &Tensor,
        opts: &ForwardOptions,
    ) -> Result<usize> {
        let bad = |name: &str, reason: String| ModelError::Input {
            name: name.to_string(),
            reason,
        };
        let dims = master.dims();
        if dims.len() != 4 || dims[1] != 3 {
            return Err(bad(
                "master",
                format!("expected (B, 3, H, W), got {dims:?}"),
            ));
        }
        if reference.dims() != dims {
            return Err(bad(
                "reference",
                format!("shape {:?} differs from master {dims:?}", reference.dims()),
            ));
        }
        for t in [master, reference] {
            if t.dtype() != DType::F32 {
                return Err(bad(
                    "master/reference",
                    format!("dtype {:?}, need f32", t.dtype()),
                ));
            }
        }
        let m = self.cfg.input_multiple();
        if !dims[2].is_multiple_of(m) || !dims[3].is_multiple_of(m) || dims[2] == 0 || dims[3] == 0
        {
            return Err(bad(
                "master",
                format!("size {}x{} not divisible by {m}", dims[2], dims[3]),
            ));
        }
        if let Some(kv) = opts.key_valid {
            let p = self.cfg.patch_size();
            let n = (dims[2] / p) * (dims[3] / p);
            if kv.dims() != [dims[0], n] {
                return Err(bad(
                    "key_valid",
                    format!("expected ({}, {n}), got {:?}", dims[0], kv.dims()),
                ));
            }
        }
        Ok(dims[0])
    }

    /// Encoder and decoder; keeps every cross-attention trace.
    pub(crate) fn run(
        &self,
        master: &Tensor,
        reference: &Tensor,
        opts: &ForwardOptions,
    ) -> Result<Run> {
        let b = self.check_inputs(master, reference, opts)?;
        let both = opts.both_views;
        let x = Tensor::cat(&[master, reference], 0)?.affine(2.0, -1.0)?;
        let emb = self.embed.forward(&x)?;
        let grid = emb.grid;
        let pos = self.tokens.pos_embed(grid)?;
        let toks = self.tokens.forward(&emb.tokens, &pos)?;
        let mut m = toks.narrow(0, 0, b)?;
        let mut r = toks.narrow(0, b, b)?;
        let key_bias = opts.key_valid.map(mask_to_bias).transpose()?;

        let levels = self.cfg.levels();
        let mut m_levels: Vec<Option<Tensor>> = vec![None; levels];
        let mut r_levels: Vec<Option<Tensor>> = vec![None; levels];
        let mut record = |level: usize, m: &Tensor, r: &Tensor| {
            if self.tapped[level] {
                m_levels[level] = Some(m.clone());
                if both {
                    r_levels[level] = Some(r.clone());
                }
            }
        };
        for (i, (ms, rs)) in self.master_sa.iter().zip(&self.reference_sa).enumerate() {
            m = ms.forward(&m)?;
            r = rs.forward(&r)?;
            record(i, &m, &r);
        }
        let mut traces = Vec::with_capacity(self.dcr.len());
        for (j, block) in self.dcr.iter().enumerate() {
            if let Some(ca) = &block.ca {
                let (rectified, trace) = ca.forward(&m, &r, grid, key_bias.as_ref())?;
                traces.push(trace);
                m = rectified;
            }
            let level = self.cfg.l_sa + 2 * j;
            record(level, &m, &r);
            let with_pos = |t: &Tensor| -> candle_core::Result<Tensor> {
                if self.cfg.readd_pos_embed {
                    t.broadcast_add(&pos)
                } else {
                    Ok(t.clone())
                }
            };
            m = block.master_sa.forward(&with_pos(&m)?)?;
            if both || j + 1 < self.dcr.len() {
                r = block.reference_sa.forward(&with_pos(&r)?)?;
            }
            record(level + 1, &m, &r);
        }

        let mut sweep_weights = None;
        let cue = match (self.cfg.disparity_to_head, &self.correlation, traces.last()) {
            (true, Some(correlation), _) => {
                let sweep = opts.sweep.ok_or_else(|| ModelError::Input {
                    name: "sweep".into(),
                    reason: "the correlation readout needs the rig's sweep grid: set \
                             ForwardOptions::sweep (chi_train::sweep::sweep_grid builds it from \
                             the pair's rig)"
                        .into(),
                })?;
                let p = correlation.weights(&emb.taps[0], sweep)?;
                let cue = correlation.cue(&p, sweep)?;
                sweep_weights = Some(p);
                Some(cue)
            }
            (true, None, Some(last)) => Some(crate::dcr_block::stereo_cue(
                &last.combined,
                grid,
                self.cfg.match_offset_window,
            )?),
            _ => None,
        };
        let (master_depth, reference_depth, master_readout) = if both {
            let cat_levels = m_levels
                .iter()
                .zip(&r_levels)
                .map(|(m, r)| match (m, r) {
                    (Some(m), Some(r)) => Tensor::cat(&[m, r], 0).map(Some),
                    _ => Ok(None),
                })
                .collect::<candle_core::Result<Vec<_>>>()?;
            // the reference view has no cross-attention: its cue is absent
            let cue = cue.map(|c| c.with_absent_copy()).transpose()?;
            let (depth, readout) =
                self.decoder
                    .forward(&cat_levels, &emb.taps, grid, cue.as_ref())?;
            let readout = readout
                .map(|r| -> candle_core::Result<StereoReadout> {
                    Ok(StereoReadout {
                        depth: r.depth.narrow(0, 0, b)?,
                        confidence: r.confidence.narrow(0, 0, b)?,
                        mono: r.mono.narrow(0, 0, b)?,
                    })
                })
                .transpose()?;
            (
                depth.narrow(0, 0, b)?,
                Some(depth.narrow(0, b, b)?),
                readout,
            )
        } else {
            let taps = [emb.taps[0].narrow(0, 0, b)?, emb.taps[1].narrow(0, 0, b)?];
            let (depth, readout) = self.decoder.forward(&m_levels, &taps, grid, cue.as_ref())?;
            (depth, None, readout)
        };
        let last_heat = match traces.last() {
            Some(last) => last.heat.reshape((b, 1, grid.0, grid.1))?,
            None => Tensor::ones((b, 1, grid.0, grid.1), DType::F32, master.device())?,
        };
        Ok(Run {
            output: ChiOutput {
                master_depth,
                reference_depth,
                last_heat,
                master_readout,
                sweep_weights,
            },
            traces,
            grid,
        })
    }
}
