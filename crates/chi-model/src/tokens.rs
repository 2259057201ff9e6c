//! Class token and learned positional embedding, resized bilinearly to other token grids.

use candle_core::{Result, Tensor};
use candle_nn::{Init, VarBuilder};

use chi_nn::resize::resize_bilinear;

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

/// Key validity `(N,)` in `{0, 1}` from one flag per token of the grid, row-major (for a
/// fisheye, `chi_geometry::Camera::patch_mask`: the patches whose centre lies in the
/// image circle). Stack it to `(B, N)` for [`crate::ForwardOptions::key_valid`].
pub fn key_validity(valid: &[bool], dev: &candle_core::Device) -> Result<Tensor> {
    let mask: Vec<f32> = valid.iter().map(|&v| f32::from(u8::from(v))).collect();
    Tensor::from_vec(mask, valid.len(), dev)
}
