//! Depth head: conv3x3 `F -> F/2`, bilinear x2, conv3x3 `-> C_head`, ReLU, conv1x1 `-> 1`,
//! and the mapping of the output to depth.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::config::{DecoderConfig, DisparityHead};
use chi_nn::conv::Conv;
use chi_nn::resize::{resize_bilinear, upsample2x};

/// The stereo cue the depth head reads with [`crate::ChiConfig::disparity_to_head`], on the
/// token grid (the last DCR block's log disparity and attention peak mass per mode `(B, modes,
/// rows, cols)`) or at stride 4 (the [`crate::correlation`] readout, one mode), and `present`
/// `(B, 1, 1, 1)` or per cell `(B, 1, rows, cols)`: 1 where the view has stereo, 0 where it has
/// none (the reference view when both are decoded; a correlation cell whose steps all leave
/// the reference image), which then gets the monocular depth.
#[derive(Debug, Clone)]
pub struct StereoCue {
    /// `ln |offset|` per mode, patches ([`crate::dcr_block::log_disparity`]).
    pub log_disparity: Tensor,
    /// The largest attention weight of each query per mode ([`crate::dcr_block::peak_mass`]).
    pub peak: Tensor,
    /// 1 where the cue is real, 0 where it is a placeholder.
    pub present: Tensor,
    /// The correlation's in-image share per cell `(B, 1, rows, cols)`, the fraction of its
    /// steps inside the reference image (`None` for the attention's cue).
    pub in_image: Option<Tensor>,
}

impl StereoCue {
    /// This cue's batch followed by as many absent placeholders (the decoding of both views).
    pub fn with_absent_copy(&self) -> Result<Self> {
        let twice = |t: &Tensor| Tensor::cat(&[t, &t.zeros_like()?], 0);
        Ok(Self {
            log_disparity: twice(&self.log_disparity)?,
            peak: twice(&self.peak)?,
            present: twice(&self.present)?,
            in_image: self.in_image.as_ref().map(twice).transpose()?,
        })
    }
}

/// What the blend ([`crate::config::DisparityHead::Blend`]) read off its stereo cue, at the
/// resolution of the depth: the stereo-only depth `f B / disparity` and the confidence `c` with
/// which it entered the depth, both `(B, 1, H, W)`.
#[derive(Debug, Clone)]
pub struct StereoReadout {
    /// Depth from the disparity alone (metres, within the depth range).
    pub depth: Tensor,
    /// The blend's confidence in `(0, 1)` (0 where the cue is absent).
    pub confidence: Tensor,
    /// Depth from the monocular branch alone (metres), what the blend falls back to.
    pub mono: Tensor,
}

/// The learned parameters through which the head reads the [`StereoCue`].
#[derive(Debug, Clone)]
enum DisparityUse {
    /// `decoder.head.disparity`: one weight per mode on the log disparity added to the logit.
    Add { weights: Tensor },
    /// [`crate::config::DisparityHead::Blend`]: `decoder.head.disparity` (mode logits of a
    /// softmax; absent for a one-mode cue), `decoder.head.stereo_scale` (`ln(patch / (f B))`), `decoder.head.peak` (one
    /// weight per mode on the peak mass), `decoder.head.confidence` (conv1x1) and, with
    /// `correlation.in_image_share`, `decoder.head.in_image_share` (a weight on the cue's
    /// in-image share).
    Blend {
        modes: Option<Tensor>,
        scale: Tensor,
        peak: Tensor,
        confidence: Conv,
        in_image_share: Option<Tensor>,
    },
}

/// The depth head (parameters `decoder.head.{conv1,conv2,conv3}`, and those of the disparity
/// use with [`crate::ChiConfig::disparity_to_head`]).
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
    disparity: Option<DisparityUse>,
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
    /// Builds the head for the decoder settings and the depth range; `disparity` = `Some((how,
    /// modes))` adds the parameters that read a [`StereoCue`] of `modes` modes (`add`: weights
    /// starting at `1 / modes` each; `blend`: equal mode weights, scale 0 until
    /// [`Self::stereo_scale_name`] is set from a rig, confidence 1/2; with `in_image_share` a
    /// blend's confidence also reads the cue's in-image share, through a weight starting at 0).
    pub fn new(
        cfg: &DecoderConfig,
        min_depth: f64,
        max_depth: f64,
        disparity: Option<(DisparityHead, usize)>,
        in_image_share: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let half = (cfg.features / 2).max(1);
        let disparity = match disparity {
            None => None,
            Some((DisparityHead::Add, modes)) => Some(DisparityUse::Add {
                weights: vb.get_with_hints(modes, "disparity", Init::Const(1.0 / modes as f64))?,
            }),
            Some((DisparityHead::Blend, modes)) => Some(DisparityUse::Blend {
                modes: (modes > 1)
                    .then(|| vb.get_with_hints(modes, "disparity", Init::Const(0.0)))
                    .transpose()?,
                scale: vb.get_with_hints(1, Self::stereo_scale_name(), Init::Const(0.0))?,
                peak: vb.get_with_hints(modes, "peak", Init::Const(0.0))?,
                confidence: Conv::with_bias_init(
                    cfg.head_channels,
                    1,
                    1,
                    1,
                    Some(Init::Const(0.0)),
                    vb.pp("confidence"),
                )?,
                in_image_share: in_image_share
                    .then(|| vb.get_with_hints(1, "in_image_share", Init::Const(0.0)))
                    .transpose()?,
            }),
        };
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

    /// Bilinear x2 upsampling of a [`StereoReadout`] (its depth as [`Self::upsample_depth`]).
    pub fn upsample_readout(&self, readout: &StereoReadout) -> Result<StereoReadout> {
        Ok(StereoReadout {
            depth: self.upsample_depth(&readout.depth)?,
            confidence: upsample2x(&readout.confidence, self.align_corners)?,
            mono: self.upsample_depth(&readout.mono)?,
        })
    }

    /// Maps `s` in `(0, 1)` to depth (see the type's doc).
    pub fn depth_from_sigmoid(&self, s: &Tensor) -> Result<Tensor> {
        s.affine(self.max_disp - self.min_disp, self.min_disp)?
            .recip()
    }

    /// Name of the blend's stereo scale parameter (below `decoder.head`), which training
    /// sets from its rig.
    pub fn stereo_scale_name() -> &'static str {
        "stereo_scale"
    }

    /// Depth `(B, 1, 2H, 2W)` from the fused features `x` `(B, F, H, W)` and, for a head built
    /// with a disparity use, the [`StereoCue`] (resized bilinearly to the logit).
    pub fn forward(&self, x: &Tensor, cue: Option<&StereoCue>) -> Result<Tensor> {
        self.forward_with_readout(x, cue).map(|(depth, _)| depth)
    }

    /// [`Self::forward`] and, for the blend, its [`StereoReadout`] (`(B, 1, 2H, 2W)` each).
    pub fn forward_with_readout(
        &self,
        x: &Tensor,
        cue: Option<&StereoCue>,
    ) -> Result<(Tensor, Option<StereoReadout>)> {
        let h = upsample2x(&self.conv1.forward(x)?, self.align_corners)?;
        let h = self.conv2.forward(&h)?.relu()?;
        let logit = self.conv3.forward(&h)?;
        let (_, _, rows, cols) = logit.dims4()?;
        let on_logit = |t: &Tensor| resize_bilinear(t, rows, cols, self.align_corners);
        let present = |cue: &StereoCue| -> Result<Tensor> {
            match cue.present.dims4()? {
                (_, _, 1, 1) => Ok(cue.present.clone()),
                _ => on_logit(&cue.present),
            }
        };
        let per_mode = |t: &Tensor, w: &Tensor| -> Result<Tensor> {
            let modes = w.dims1()?;
            t.broadcast_mul(&w.reshape((1, modes, 1, 1))?)?
                .sum_keepdim(1)
        };
        match (&self.disparity, cue) {
            (None, None) => Ok((
                self.depth_from_sigmoid(&candle_nn::ops::sigmoid(&logit)?)?,
                None,
            )),
            (Some(DisparityUse::Add { weights }), Some(cue)) => {
                let term = per_mode(&on_logit(&cue.log_disparity)?, weights)?
                    .broadcast_mul(&present(cue)?)?;
                let s = candle_nn::ops::sigmoid(&(logit + term)?)?;
                Ok((self.depth_from_sigmoid(&s)?, None))
            }
            (
                Some(DisparityUse::Blend {
                    modes,
                    scale,
                    peak,
                    confidence,
                    in_image_share,
                }),
                Some(cue),
            ) => {
                let mono = self
                    .depth_from_sigmoid(&candle_nn::ops::sigmoid(&logit)?)?
                    .recip()?
                    .log()?;
                let log_disparity = on_logit(&cue.log_disparity)?;
                let log_disparity = match modes {
                    Some(m) => per_mode(&log_disparity, &candle_nn::ops::softmax(m, 0)?)?,
                    None => log_disparity,
                };
                let stereo = log_disparity.broadcast_add(&scale.reshape((1, 1, 1, 1))?)?;
                let mut c = (confidence.forward(&h)? + per_mode(&on_logit(&cue.peak)?, peak)?)?;
                if let Some(w) = in_image_share {
                    let Some(share) = &cue.in_image else {
                        candle_core::bail!("depth head: the stereo cue has no in-image share");
                    };
                    c = (c + per_mode(&on_logit(share)?, w)?)?;
                }
                let c = candle_nn::ops::sigmoid(&c)?.broadcast_mul(&present(cue)?)?;
                let log_inverse = (&mono + c.mul(&(&stereo - &mono)?)?)?;
                let to_depth = |log_inverse: &Tensor| {
                    log_inverse
                        .exp()?
                        .clamp(self.min_disp, self.max_disp)?
                        .recip()
                };
                let readout = StereoReadout {
                    depth: to_depth(&stereo)?,
                    confidence: c,
                    mono: to_depth(&mono)?,
                };
                Ok((to_depth(&log_inverse)?, Some(readout)))
            }
            (Some(_), None) => candle_core::bail!("depth head: the stereo cue is missing"),
            (None, Some(_)) => candle_core::bail!("depth head: built without a disparity use"),
        }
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

    /// A cue of 2 modes on a 2x3 token grid, every value the same.
    fn cue(log_disparity: f32, peak: f32, present: f32) -> StereoCue {
        let full = |v: f32, shape: (usize, usize, usize, usize)| {
            Tensor::full(v, shape, &Device::Cpu).unwrap()
        };
        StereoCue {
            log_disparity: full(log_disparity, (1, 2, 2, 3)),
            peak: full(peak, (1, 2, 2, 3)),
            present: full(present, (1, 1, 1, 1)),
            in_image: None,
        }
    }

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn the_blend_is_mono_without_a_cue_f_b_over_disparity_when_confident_and_the_log_midpoint_between(
    ) {
        let cfg = crate::presets::micro().decoder;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let head =
            DepthHead::new(&cfg, 0.1, 100.0, Some((DisparityHead::Blend, 2)), false, vb).unwrap();
        // 8-pixel patches on a rig with f B = 38.4 px m: scale = ln(8 / 38.4)
        let set = |name: &str, t: Tensor| varmap.data().lock().unwrap()[name].set(&t).unwrap();
        set(
            "stereo_scale",
            Tensor::new(&[(8f32 / 38.4).ln()], &Device::Cpu).unwrap(),
        );
        let weight = varmap.data().lock().unwrap()["confidence.weight"]
            .as_tensor()
            .zeros_like()
            .unwrap();
        set("confidence.weight", weight);
        let x = Tensor::rand(-1f32, 1.0, (1, cfg.features, 4, 6), &Device::Cpu).unwrap();
        // an offset of 2 patches = 16 px: f B / d = 2.4 m
        let two = 2f32.ln();
        let mono = values(&head.forward(&x, Some(&cue(two, 0.0, 0.0))).unwrap());
        set(
            "confidence.bias",
            Tensor::new(&[40f32], &Device::Cpu).unwrap(),
        );
        let (stereo, readout) = head
            .forward_with_readout(&x, Some(&cue(two, 0.0, 1.0)))
            .unwrap();
        let readout = readout.unwrap();
        assert!(values(&readout.confidence)
            .iter()
            .all(|&c| (c - 1.0).abs() < 1e-6));
        for (z, s) in values(&stereo).iter().zip(values(&readout.depth)) {
            assert!((z - 2.4).abs() < 1e-4 && (s - 2.4).abs() < 1e-4, "{z} {s}");
        }
        // the monocular branch is still read out where the blend ignores it
        for (r, m) in values(&readout.mono).iter().zip(&mono) {
            assert!((r - m).abs() < 1e-5 * m, "{r} {m}");
        }
        set(
            "confidence.bias",
            Tensor::new(&[0f32], &Device::Cpu).unwrap(),
        );
        let half = values(&head.forward(&x, Some(&cue(two, 0.0, 1.0))).unwrap());
        for (h, m) in half.iter().zip(&mono) {
            assert!((h - (m * 2.4).sqrt()).abs() < 1e-4 * h, "{h} {m}");
        }
        // the peak mass moves the confidence through its weights: 0.5 + 0.5 in both modes of
        // weight 1 each is a logit of 1
        set("peak", Tensor::new(&[1f32, 1.0], &Device::Cpu).unwrap());
        let (_, readout) = head
            .forward_with_readout(&x, Some(&cue(two, 0.5, 1.0)))
            .unwrap();
        let expected = 1.0 / (1.0 + (-1f32).exp());
        assert!(values(&readout.unwrap().confidence)
            .iter()
            .all(|&c| (c - expected).abs() < 1e-5));
    }

    #[test]
    fn the_in_image_share_moves_the_blends_confidence_logit_by_its_weight() {
        let cfg = crate::presets::micro().decoder;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let head =
            DepthHead::new(&cfg, 0.1, 100.0, Some((DisparityHead::Blend, 1)), true, vb).unwrap();
        let set = |name: &str, t: Tensor| varmap.data().lock().unwrap()[name].set(&t).unwrap();
        let weight = varmap.data().lock().unwrap()["confidence.weight"]
            .as_tensor()
            .zeros_like()
            .unwrap();
        set("confidence.weight", weight);
        let x = Tensor::rand(-1f32, 1.0, (1, cfg.features, 4, 6), &Device::Cpu).unwrap();
        // one mode; the share 1/4 in the left column of the 2x3 cue grid, 1 elsewhere
        let full = |v: f32| Tensor::full(v, (1, 1, 2, 3), &Device::Cpu).unwrap();
        let share =
            Tensor::new(&[[[[0.25f32, 1.0, 1.0], [0.25, 1.0, 1.0]]]], &Device::Cpu).unwrap();
        let cue = StereoCue {
            log_disparity: full(0.0),
            peak: full(0.0),
            present: Tensor::ones((1, 1, 1, 1), DType::F32, &Device::Cpu).unwrap(),
            in_image: Some(share),
        };
        let confidence = |head: &DepthHead, cue: &StereoCue| {
            values(
                &head
                    .forward_with_readout(&x, Some(cue))
                    .unwrap()
                    .1
                    .unwrap()
                    .confidence,
            )
        };
        // the weight starts at 0: the confidence is the untrained 1/2 everywhere
        assert!(confidence(&head, &cue)
            .iter()
            .all(|&c| (c - 0.5).abs() < 1e-6));
        // weight 4: logits 4 where the share is 1 (the right columns of the 8x12 output, far
        // from the resized grid's border), 1 at the left edge
        set(
            "in_image_share",
            Tensor::new(&[4f32], &Device::Cpu).unwrap(),
        );
        let c = confidence(&head, &cue);
        let sigmoid = |l: f32| 1.0 / (1.0 + (-l).exp());
        for row in c.chunks(12) {
            assert!((row[11] - sigmoid(4.0)).abs() < 1e-5, "{row:?}");
            assert!(
                row[0] < sigmoid(1.5) && row[0] >= sigmoid(1.0) - 1e-5,
                "{row:?}"
            );
        }
        // a cue without the share is refused by a head that reads it
        let without = StereoCue {
            in_image: None,
            ..cue
        };
        let err = head.forward(&x, Some(&without)).unwrap_err().to_string();
        assert!(err.contains("in-image share"), "{err}");
    }

    #[test]
    fn the_log_disparity_moves_the_logit_by_the_weight_sum_times_its_change() {
        let cfg = crate::presets::micro().decoder;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let head =
            DepthHead::new(&cfg, 0.1, 100.0, Some((DisparityHead::Add, 2)), false, vb).unwrap();
        let x = Tensor::rand(-1f32, 1.0, (1, cfg.features, 4, 6), &Device::Cpu).unwrap();
        let ld = |v: f32| cue(v, 0.0, 1.0);
        // the weights start at 1/2 each: a log disparity raised by ln 2 in both modes doubles
        // the odds s / (1 - s), nearly doubling the small s = (1 / depth - 1 / max) / range: a
        // rectified pinhole rig's f B / disparity
        let near = head.forward(&x, Some(&ld(2f32.ln()))).unwrap();
        let far = head.forward(&x, Some(&ld(0.0))).unwrap();
        // a view without a cross-attention is not moved
        let absent = head.forward(&x, Some(&cue(2f32.ln(), 0.0, 0.0))).unwrap();
        let diff = (absent - &far).unwrap().abs().unwrap();
        assert!(diff.max_all().unwrap().to_scalar::<f32>().unwrap() < 1e-6);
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
