//! Gated positional cross-attention (learnable epipolar geometry).
//!
//! `A = (1 - sigmoid(g)) A_content + sigmoid(g) A_pos` with
//! `A_pos = softmax(-|tau| q_i)` (quadratic) or `softmax(-|tau| q_i^2)` (conic), where
//! `q_i(dx, dy) = v_i . (1, dx, dy, dx dy, dx^2, dy^2)` and `(dx, dy)` is the key's offset
//! from query `i` in patch units. Both terms are row-stochastic, so the paper's `norm[.]`
//! is the identity and is not applied.

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::config::{GpcaConfig, GpcaInit, GpcaMode, ScoreForm};
use crate::tokens::resize_grid_table;
use chi_nn::gpca::{curve_scores, gated_mix};
use chi_nn::softmax::MASK_BIAS;

/// Coefficients of the rectified-stereo prior `q = dy^2`.
const RECTILINEAR: [f32; 6] = [0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
/// Starting point of the learned curves: constant 1 plus the rectified prior.
pub const LEARNED_BASE: [f32; 6] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
/// Starting point of `gpca.init = "zero"`: the constant alone (no positional preference).
const ZERO_BASE: [f32; 6] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];

/// Additive bias `(N, N)` keeping only keys in the query's row (the `linear` zone).
pub fn row_zone_bias(grid: (usize, usize), dev: &Device) -> Result<Tensor> {
    let n = grid.0 * grid.1;
    let bias: Vec<f32> = (0..n * n)
        .map(|ik| {
            let (i, k) = (ik / n, ik % n);
            if i / grid.1 == k / grid.1 {
                0.0
            } else {
                MASK_BIAS as f32
            }
        })
        .collect();
    Tensor::from_vec(bias, (n, n), dev)
}

/// The GPCA parameters of one DCR block: `gate`, `tau` and (learned mode) `coeffs`.
#[derive(Debug, Clone)]
pub struct Gpca {
    mode: GpcaMode,
    score: ScoreForm,
    gate: Option<Tensor>,
    tau: Option<Tensor>,
    /// Offsets from `base`, `(N0, 5)` or `(N0, 6)` with a learned constant.
    coeffs: Option<Tensor>,
    /// [`LEARNED_BASE`], or the constant alone for `gpca.init = "zero"`.
    base: [f32; 6],
    /// Frozen curves (`gpca.trainable = false`) take no gradient.
    trainable: bool,
    /// The offsets variable's name in the `VarMap`.
    coeffs_name: String,
    grid: (usize, usize),
}

impl Gpca {
    /// Builds the parameters for the training token `grid`.
    pub fn new(cfg: &GpcaConfig, grid: (usize, usize), vb: VarBuilder) -> Result<Self> {
        let active = cfg.mode != GpcaMode::None;
        let gate = active
            .then(|| vb.get_with_hints(1, "gate", Init::Const(cfg.gate_init)))
            .transpose()?;
        // In the `linear` zone every key has dy = 0, so `tau` would have no effect.
        let tau = (active && cfg.mode != GpcaMode::Linear)
            .then(|| vb.get_with_hints(1, "tau", Init::Const(cfg.tau_init)))
            .transpose()?;
        let width = if cfg.learn_constant { 6 } else { 5 };
        let coeffs = (cfg.mode == GpcaMode::Learned)
            .then(|| vb.get_with_hints((grid.0 * grid.1, width), "coeffs", Init::Const(0.0)))
            .transpose()?;
        Ok(Self {
            mode: cfg.mode,
            score: cfg.score,
            gate,
            tau,
            coeffs,
            base: match cfg.init {
                GpcaInit::Zero => ZERO_BASE,
                GpcaInit::Rectilinear | GpcaInit::Calibrated | GpcaInit::CalibratedSegment => {
                    LEARNED_BASE
                }
            },
            trainable: cfg.trainable,
            coeffs_name: vb.pp("coeffs").prefix(),
            grid,
        })
    }

    /// The offsets variable (name, value) that makes the learned curves `v_i` equal
    /// `curves` (row-major over the training grid, e.g. fitted to a rig's epipolar curves),
    /// `None` unless the mode is `learned`. A `None` query keeps the base curve. Without a
    /// learned constant the constant column is dropped (in the quadratic form it has no
    /// effect).
    pub fn curve_init(
        &self,
        curves: &[Option<[f64; 6]>],
        dev: &Device,
    ) -> Result<Option<(String, Tensor)>> {
        let Some(coeffs) = &self.coeffs else {
            return Ok(None);
        };
        let n = self.grid.0 * self.grid.1;
        if curves.len() != n {
            candle_core::bail!("gpca: {} curves for a grid of {n} queries", curves.len());
        }
        let width = coeffs.dim(1)?;
        let skip = 6 - width;
        let values: Vec<f32> = curves
            .iter()
            .flat_map(|v| (skip..6).map(move |k| v.map_or(0.0, |v| v[k] as f32 - self.base[k])))
            .collect();
        let value = Tensor::from_vec(values, (n, width), dev)?;
        Ok(Some((self.coeffs_name.clone(), value)))
    }

    /// The prior mode.
    pub fn mode(&self) -> GpcaMode {
        self.mode
    }

    /// `sigmoid(g)` (shape `(1,)`), unless the mode is `none`.
    pub fn gate(&self) -> Result<Option<Tensor>> {
        self.gate.as_ref().map(candle_nn::ops::sigmoid).transpose()
    }

    /// `|tau|` (shape `(1,)`) of the `learned` and `rectilinear` modes.
    pub fn tau(&self) -> Result<Option<Tensor>> {
        self.tau.as_ref().map(Tensor::abs).transpose()
    }

    /// Curve coefficients `v_i` `(N, 6)` for every query patch of `grid` (`learned` and
    /// `rectilinear` modes). Learned curves are `(1, 0, 0, 0, 0, 1)` plus learned offsets
    /// (initialised to 0, i.e. the rectified prior; the constant alone with `gpca.init =
    /// "zero"`), resized bilinearly to other grids.
    pub fn coefficients(&self, grid: (usize, usize), dev: &Device) -> Result<Option<Tensor>> {
        let n = grid.0 * grid.1;
        match (self.mode, &self.coeffs) {
            (GpcaMode::None | GpcaMode::Linear, _) => Ok(None),
            (GpcaMode::Learned, Some(c)) => {
                let c = if self.trainable {
                    c.clone()
                } else {
                    c.detach()
                };
                let c = resize_grid_table(&c, self.grid, grid)?;
                let c = if c.dim(1)? == 5 {
                    Tensor::cat(&[&Tensor::zeros((n, 1), c.dtype(), dev)?, &c], 1)?
                } else {
                    c
                };
                let base = Tensor::new(&self.base, dev)?.unsqueeze(0)?;
                Ok(Some(c.broadcast_add(&base)?))
            }
            _ => Ok(Some(
                Tensor::new(&RECTILINEAR, dev)?
                    .unsqueeze(0)?
                    .repeat((n, 1))?,
            )),
        }
    }

    /// Positional scores `(N, N)` before masking and softmax: `-|tau| q` or `-|tau| q^2`;
    /// zeros in the `linear` mode (uniform over the row zone); `None` in mode `none`.
    pub fn positional_scores(&self, grid: (usize, usize), dev: &Device) -> Result<Option<Tensor>> {
        let n = grid.0 * grid.1;
        match self.mode {
            GpcaMode::None => return Ok(None),
            GpcaMode::Linear => return Ok(Some(Tensor::zeros((n, n), DType::F32, dev)?)),
            GpcaMode::Learned | GpcaMode::Rectilinear => {}
        }
        let (Some(v), Some(tau)) = (self.coefficients(grid, dev)?, self.tau()?) else {
            return Ok(None);
        };
        let q = curve_scores(&v, grid)?;
        let q = match self.score {
            ScoreForm::Quadratic => q,
            ScoreForm::Conic => q.sqr()?,
        };
        Ok(Some(q.broadcast_mul(&tau.neg()?)?))
    }

    /// Additive zone bias `(N, N)` for the `linear` mode.
    pub fn zone_bias(&self, grid: (usize, usize), dev: &Device) -> Result<Option<Tensor>> {
        (self.mode == GpcaMode::Linear)
            .then(|| row_zone_bias(grid, dev))
            .transpose()
    }

    /// Gated mixture of content `(B, s, Nq, Nk)` and positional `(B', Nq, Nk)` attention.
    pub fn combine(&self, content: &Tensor, positional: Option<&Tensor>) -> Result<Tensor> {
        match (positional, self.gate()?) {
            (Some(pos), Some(gate)) => gated_mix(content, pos, &gate),
            _ => Ok(content.clone()),
        }
    }
}
