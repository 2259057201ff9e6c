//! Depth head: conv3x3 `F -> F/2`, bilinear x2, conv3x3 `-> C_head`, ReLU, conv1x1 `-> 1`,
//! and the mapping of the output to depth.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::config::DecoderConfig;
use chi_nn::conv::Conv;
use chi_nn::resize::{resize_bilinear, upsample2x};

/// The depth head (parameters `decoder.head.{conv1,conv2,conv3}`, and `decoder.head.disparity`
/// with [`crate::ChiConfig::disparity_to_head`]).
///
/// Mapping (Monodepth2's disparity scaling): with `s = sigmoid(conv3(...))` in `(0, 1)`,
/// `1 / depth = 1 / max_depth + (1 / min_depth - 1 / max_depth) * s`, so depth lies in
/// `(min_depth, max_depth)` and is linear in inverse depth. The last conv's bias starts at
/// the logit of [`initial_depth`] (the geometric mean of the range, 3.2 m for 0.1-100 m):
/// the sigmoid's midpoint would start every pixel at ~2 `min_depth` (0.2 m), disparities of
/// tens of pixels that small models took hundreds of steps to leave.
#[derive(Debug, Clone)]
pub struct DepthHead {
    conv1: Conv,
    conv2: Conv,
    conv3: Conv,
    /// One weight per polarized mode on the log disparity added to the logit.
    disparity: Option<Tensor>,
    align_corners: bool,
    min_disp: f64,
    max_disp: f64,
}

/// The depth every pixel starts near: `sqrt(min_depth * max_depth)`.
pub fn initial_depth(min_depth: f64, max_depth: f64) -> f64 {
    (min_depth * max_depth).sqrt()
}

/// The sigmoid input that maps to [`initial_depth`].
fn initial_logit(min_depth: f64, max_depth: f64) -> f64 {
    let (lo, hi) = (1.0 / max_depth, 1.0 / min_depth);
    let s = (1.0 / initial_depth(min_depth, max_depth) - lo) / (hi - lo);
    (s / (1.0 - s)).ln()
}

impl DepthHead {
    /// Builds the head for the decoder settings and the depth range; `disparity_modes` > 0
    /// adds the log-disparity weights (starting at `1 / disparity_modes` each).
    pub fn new(
        cfg: &DecoderConfig,
        min_depth: f64,
        max_depth: f64,
        disparity_modes: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let half = (cfg.features / 2).max(1);
        let disparity = (disparity_modes > 0)
            .then(|| {
                let start = Init::Const(1.0 / disparity_modes as f64);
                vb.get_with_hints(disparity_modes, "disparity", start)
            })
            .transpose()?;
        Ok(Self {
            disparity,
            conv1: Conv::new(cfg.features, half, 3, 1, true, vb.pp("conv1"))?,
            conv2: Conv::new(half, cfg.head_channels, 3, 1, true, vb.pp("conv2"))?,
            conv3: Conv::with_bias_init(
                cfg.head_channels,
                1,
                1,
                1,
                Some(Init::Const(initial_logit(min_depth, max_depth))),
                vb.pp("conv3"),
            )?,
            align_corners: cfg.align_corners,
            min_disp: 1.0 / max_depth,
            max_disp: 1.0 / min_depth,
        })
    }

    /// Bilinear x2 upsampling of a depth map (interpolated in inverse depth, which the head
    /// predicts linearly).
    pub fn upsample_depth(&self, depth: &Tensor) -> Result<Tensor> {
        upsample2x(&depth.recip()?, self.align_corners)?.recip()
    }

    /// Maps `s` in `(0, 1)` to depth (see the type's doc).
    pub fn depth_from_sigmoid(&self, s: &Tensor) -> Result<Tensor> {
        s.affine(self.max_disp - self.min_disp, self.min_disp)?
            .recip()
    }

    /// Depth `(B, 1, 2H, 2W)` from the fused features `x` `(B, F, H, W)` and, with the
    /// disparity weights, the log disparity `(B, modes, rows, cols)` on the token grid
    /// (resized bilinearly to the logit).
    pub fn forward(&self, x: &Tensor, log_disparity: Option<&Tensor>) -> Result<Tensor> {
        let h = upsample2x(&self.conv1.forward(x)?, self.align_corners)?;
        let h = self.conv2.forward(&h)?.relu()?;
        let mut logit = self.conv3.forward(&h)?;
        match (&self.disparity, log_disparity) {
            (Some(weights), Some(ld)) => {
                let (_, _, rows, cols) = logit.dims4()?;
                let ld = resize_bilinear(ld, rows, cols, self.align_corners)?;
                let modes = weights.dims1()?;
                let term = ld
                    .broadcast_mul(&weights.reshape((1, modes, 1, 1))?)?
                    .sum_keepdim(1)?;
                logit = (logit + term)?;
            }
            (None, None) => {}
            (Some(_), None) => candle_core::bail!("depth head: the log disparity is missing"),
            (None, Some(_)) => candle_core::bail!("depth head: built without disparity weights"),
        }
        self.depth_from_sigmoid(&candle_nn::ops::sigmoid(&logit)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    /// The logit `ln(s / (1 - s))` behind a depth map of the head.
    fn logit(head: &DepthHead, depth: &Tensor) -> Vec<f32> {
        let s = depth
            .recip()
            .unwrap()
            .affine(
                1.0 / (head.max_disp - head.min_disp),
                -head.min_disp / (head.max_disp - head.min_disp),
            )
            .unwrap();
        let odds = (&s / (1.0 - &s).unwrap()).unwrap();
        odds.log()
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    #[test]
    fn the_log_disparity_moves_the_logit_by_the_weight_sum_times_its_change() {
        let cfg = crate::presets::micro().decoder;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let head = DepthHead::new(&cfg, 0.1, 100.0, 2, vb).unwrap();
        let x = Tensor::rand(-1f32, 1.0, (1, cfg.features, 4, 6), &Device::Cpu).unwrap();
        let ld = |v: f32| Tensor::full(v, (1, 2, 2, 3), &Device::Cpu).unwrap();
        // the weights start at 1/2 each: a log disparity raised by ln 2 in both modes doubles
        // the odds s / (1 - s), nearly doubling the small s = (1 / depth - 1 / max) / range: a
        // rectified pinhole rig's f B / disparity
        let near = head.forward(&x, Some(&ld(2f32.ln()))).unwrap();
        let far = head.forward(&x, Some(&ld(0.0))).unwrap();
        assert_eq!(near.dims(), [1, 1, 8, 12]);
        for (n, f) in logit(&head, &near).iter().zip(logit(&head, &far)) {
            assert!((n - f - 2f32.ln()).abs() < 1e-4, "{n} {f}");
        }
        assert!(
            head.forward(&x, None).is_err(),
            "weights without a log disparity"
        );
    }
}
