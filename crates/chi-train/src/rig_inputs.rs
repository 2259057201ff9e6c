//! What a forward pass needs from the pair's rig: the fisheye attention key mask
//! ([`crate::key_mask`]) and the correlation readout's plane sweep ([`crate::sweep`]), built
//! together so that training, evaluation, inference, `chi focus` and `chi inspect` pass the
//! same ones.

use candle_core::{Device, Result, Tensor};
use chi_geometry::StereoRig;
use chi_model::correlation::SweepGrid;
use chi_model::{ChiTransformer, ForwardOptions};

use crate::key_mask::key_mask;
use crate::sweep::sweep_grid;

/// The rig-derived inputs of `batch` pairs (each `None` where the model or rig needs none).
pub struct RigInputs {
    /// Key validity `(batch, N)`; `None` for a pinhole reference camera.
    pub key_valid: Option<Tensor>,
    /// The sweep grid; `None` for a model without the correlation readout.
    pub sweep: Option<SweepGrid>,
}

impl RigInputs {
    /// The inputs of `model` for `batch` pairs taken by `rig`.
    pub fn new(
        model: &ChiTransformer,
        rig: &StereoRig,
        batch: usize,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            key_valid: key_mask(model, rig, batch, device)?,
            sweep: sweep_grid(model, rig, batch, device)?,
        })
    }

    /// Forward options reading these inputs; `both_views` decodes the reference view too.
    pub fn options(&self, both_views: bool) -> ForwardOptions<'_> {
        ForwardOptions {
            key_valid: self.key_valid.as_ref(),
            both_views,
            sweep: self.sweep.as_ref(),
        }
    }
}
