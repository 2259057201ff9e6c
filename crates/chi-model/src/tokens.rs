//! Class token and learned positional embedding, resized bilinearly to other token grids.

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::ops::resize_bilinear;

/// Resizes a per-patch table `(gh0 * gw0, C)` laid out on `from` to the grid `to`
/// (bilinear, `align_corners = false`); returns it unchanged when the grids agree.
pub fn resize_grid_table(
    table: &Tensor,
    from: (usize, usize),
    to: (usize, usize),
) -> Result<Tensor> {
    if from == to {
        return Ok(table.clone());
    }
    let c = table.dim(1)?;
    let img = table.t()?.reshape((1, c, from.0, from.1))?;
    resize_bilinear(&img, to.0, to.1, false)?
        .reshape((c, to.0 * to.1))?
        .t()?
        .contiguous()
}

/// `cls` `(1, 1, D)` and `pos_embed` `(1, 1 + N0, D)` for the training grid.
#[derive(Debug, Clone)]
pub struct Tokens {
    cls: Tensor,
    pos_embed: Tensor,
    grid: (usize, usize),
}

impl Tokens {
    /// Creates the parameters for a `grid` of patches (normal init, std 0.02).
    pub fn new(dim: usize, grid: (usize, usize), vb: VarBuilder) -> Result<Self> {
        let init = Init::Randn {
            mean: 0.0,
            stdev: 0.02,
        };
        Ok(Self {
            cls: vb.get_with_hints((1, 1, dim), "cls", init)?,
            pos_embed: vb.get_with_hints((1, 1 + grid.0 * grid.1, dim), "pos_embed", init)?,
            grid,
        })
    }

    /// Positional embedding `(1, 1 + gh * gw, D)` for the grid `(gh, gw)`.
    pub fn pos_embed(&self, grid: (usize, usize)) -> Result<Tensor> {
        if grid == self.grid {
            return Ok(self.pos_embed.clone());
        }
        let cls_pos = self.pos_embed.narrow(1, 0, 1)?;
        let patch = self
            .pos_embed
            .narrow(1, 1, self.grid.0 * self.grid.1)?
            .squeeze(0)?;
        let patch = resize_grid_table(&patch, self.grid, grid)?.unsqueeze(0)?;
        Tensor::cat(&[cls_pos, patch], 1)
    }

    /// Prepends the class token to patch tokens `(B, N, D)` and adds `pos` (from
    /// [`Tokens::pos_embed`]).
    pub fn forward(&self, patches: &Tensor, pos: &Tensor) -> Result<Tensor> {
        let (b, _, d) = patches.dims3()?;
        let cls = self.cls.broadcast_as((b, 1, d))?;
        Tensor::cat(&[&cls, patches], 1)?.broadcast_add(pos)
    }
}

/// Validity `(N,)` in `{0, 1}` of the patches of a `grid` with `patch`-pixel patches: 1 where
/// the patch centre lies within `radius` pixels of the image point `centre = (x, y)` (the
/// circle of a fisheye image). Stack it to `(B, N)` for [`crate::ForwardOptions::key_valid`].
pub fn circular_token_mask(
    grid: (usize, usize),
    patch: usize,
    centre: (f64, f64),
    radius: f64,
    dev: &candle_core::Device,
) -> Result<Tensor> {
    let p = patch as f64;
    let mask: Vec<f32> = (0..grid.0 * grid.1)
        .map(|i| {
            let x = ((i % grid.1) as f64 + 0.5) * p - centre.0;
            let y = ((i / grid.1) as f64 + 0.5) * p - centre.1;
            if x * x + y * y <= radius * radius {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    Tensor::from_vec(mask, grid.0 * grid.1, dev)
}
