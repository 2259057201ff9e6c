//! Adam with two parameter groups (patch embedding and the rest) and step decay, as the paper
//! trains, and an optional exponential moving average of the weights (`optim.ema`, not in the
//! paper), which validation and checkpoints then use; the moments (and with the average the
//! training weights) are saved with every checkpoint so that a resumed run continues exactly.
//! (candle's `AdamW` does not expose its state, hence this small implementation.)

use std::collections::HashMap;
use std::path::Path;

use candle_core::{backprop::GradStore, DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

/// Optimiser settings (`[optim]` in a training config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Learning rate of the patch embedding (`embed.*`).
    pub lr_embed: f64,
    /// Learning rate of everything else.
    pub lr_rest: f64,
    /// Multiply both learning rates by `decay_factor` every `decay_every` steps (0 = never).
    pub decay_every: usize,
    /// Step-decay factor.
    pub decay_factor: f64,
    /// Adam beta1.
    pub beta1: f64,
    /// Adam beta2.
    pub beta2: f64,
    /// Adam epsilon.
    pub eps: f64,
    /// Decay `d` of an exponential moving average of the weights, in `[0, 1)` (0 = off):
    /// after step `t`, `avg = d_t avg + (1 - d_t) w` with `d_t = min(d, (1 + t) / (10 + t))`
    /// (the warm-up of TensorFlow's `ExponentialMovingAverage`, which decides `d_t` up to step
    /// `(10 d - 1) / (1 - d)`: 1,791 for 0.995, 4,490 for 0.998), starting from a variable's
    /// weights before its first step with a gradient; a variable without a gradient in a step
    /// (a frozen one: every step) keeps its average. With it, validation, `best/` and `last/`
    /// use the average (the training weights go to `optimizer.safetensors` for resuming).
    /// Averaging steadies a run whose validation jumps between checkpoints (Polyak and
    /// Juditsky 1992).
    #[serde(skip_serializing_if = "is_zero")]
    pub ema: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl Default for OptimConfig {
    /// The paper: 1e-5 for the embedding, 1e-4 for the rest, decayed by 10x (after 20 of 30 epochs).
    fn default() -> Self {
        Self {
            lr_embed: 1e-5,
            lr_rest: 1e-4,
            decay_every: 0,
            decay_factor: 0.1,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            ema: 0.0,
        }
    }
}

/// Prefix of the training weights in `optimizer.safetensors` when the model file holds the
/// moving average.
const TRAINING_WEIGHTS: &str = "train.";

/// One trainable variable with its Adam moments.
struct Slot {
    name: String,
    var: Var,
    embed: bool,
    m: Tensor,
    v: Tensor,
    /// The moving average of the weights (`optim.ema`), from the first step with a gradient;
    /// while [`Adam::swap_average`] has swapped it in, the training weights. Never tracked.
    ema: Option<Tensor>,
}

/// Adam over all variables of a `VarMap`, grouped by the `embed.` name prefix.
pub struct Adam {
    cfg: OptimConfig,
    slots: Vec<Slot>,
    /// Steps taken (for bias correction and decay).
    pub step: usize,
    /// Whether the variables hold the averages ([`Adam::swap_average`]).
    swapped: bool,
}

impl Adam {
    /// An optimiser with zero moments over every variable of `varmap` (sorted by name).
    pub fn new(varmap: &VarMap, cfg: OptimConfig) -> Result<Self> {
        let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let slots = names
            .into_iter()
            .map(|name| {
                let var = data[name].clone();
                let zeros = var.as_tensor().zeros_like()?;
                Ok(Slot {
                    name: name.clone(),
                    embed: name.starts_with(chi_model::EMBED_PREFIX),
                    m: zeros.clone(),
                    v: zeros,
                    var,
                    ema: None,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg,
            slots,
            step: 0,
            swapped: false,
        })
    }

    /// Exchanges every variable with its moving average (`optim.ema`; nothing without it or
    /// before the first step): the first call puts the averages into the model, the second
    /// the training weights back, bit for bit.
    pub fn swap_average(&mut self) -> Result<()> {
        for s in &mut self.slots {
            if let Some(avg) = &mut s.ema {
                let weights = s.var.as_tensor().detach().copy()?;
                s.var.set(avg)?;
                *avg = weights;
            }
        }
        self.swapped = !self.swapped;
        Ok(())
    }

    /// Learning rates (embedding, rest) at the current step.
    pub fn learning_rates(&self) -> (f64, f64) {
        let decays = if self.cfg.decay_every == 0 {
            0
        } else {
            self.step / self.cfg.decay_every
        };
        let f = self.cfg.decay_factor.powi(decays as i32);
        (self.cfg.lr_embed * f, self.cfg.lr_rest * f)
    }

    /// Global L2 norm of the gradients (variables without a gradient count as zero).
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f32> {
        let mut sum = 0f32;
        for s in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                sum += g.sqr()?.sum_all()?.to_scalar::<f32>()?;
            }
        }
        Ok(sum.sqrt())
    }

    /// The gradients `sum_i w_i g_i` of every variable over weighted gradient stores (the
    /// slices of a data-parallel step), in the order given; a variable without a gradient in
    /// any store keeps none. The first store carries the result.
    pub fn weighted_gradients(&self, parts: Vec<(f64, GradStore)>) -> Result<GradStore> {
        let mut sums = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let var = s.var.as_tensor();
            let mut sum: Option<Tensor> = None;
            for (w, grads) in &parts {
                if let Some(g) = grads.get(var) {
                    let g = g.affine(*w, 0.0)?;
                    sum = Some(match sum {
                        Some(acc) => (acc + g)?,
                        None => g,
                    });
                }
            }
            sums.extend(sum.map(|g| (var, g)));
        }
        let Some((_, mut merged)) = parts.into_iter().next() else {
            candle_core::bail!("Adam::weighted_gradients: no gradient stores");
        };
        for (var, g) in sums {
            merged.insert(var, g);
        }
        Ok(merged)
    }

    /// Names of variables whose gradient is missing or not finite.
    pub fn bad_gradients(&self, grads: &GradStore) -> Result<Vec<String>> {
        let mut bad = Vec::new();
        for s in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                if !g.sqr()?.sum_all()?.to_scalar::<f32>()?.is_finite() {
                    bad.push(s.name.clone());
                }
            }
        }
        Ok(bad)
    }

    /// One Adam step with bias correction, then the moving average's update (`optim.ema`).
    pub fn apply(&mut self, grads: &GradStore) -> Result<()> {
        if self.swapped {
            candle_core::bail!(
                "Adam::apply: the variables hold the averages; swap them back first"
            );
        }
        let (lr_embed, lr_rest) = self.learning_rates();
        self.step += 1;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let c1 = 1.0 - b1.powi(self.step as i32);
        let c2 = 1.0 - b2.powi(self.step as i32);
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            // candle detaches the gradients of inner nodes but not of variables: a variable's
            // gradient (e.g. `x^T dy` of a matmul) still records the op that made it, and with it
            // the step's forward graph. Moments built from it would chain every step's graph
            // to the next (2 MB per `small` step, docs/performance.md "Memory over a run").
            let g = g.detach();
            s.m = (s.m.affine(b1, 0.0)? + g.affine(1.0 - b1, 0.0)?)?;
            s.v = (s.v.affine(b2, 0.0)? + g.sqr()?.affine(1.0 - b2, 0.0)?)?;
            let lr = if s.embed { lr_embed } else { lr_rest };
            let update =
                s.m.affine(1.0 / c1, 0.0)?
                    .div(&(s.v.affine(1.0 / c2, 0.0)?.sqrt()? + self.cfg.eps)?)?;
            // The average is built from detached weights: ops on the variable itself would be
            // recorded and chain every step's average to the one before (the moments' leak).
            if self.cfg.ema > 0.0 && s.ema.is_none() {
                s.ema = Some(s.var.as_tensor().detach().copy()?);
            }
            s.var.set(&(s.var.as_tensor() - update.affine(lr, 0.0)?)?)?;
            if let Some(avg) = s.ema.take() {
                let t = self.step as f64;
                let d = self.cfg.ema.min((1.0 + t) / (10.0 + t));
                let weights = s.var.as_tensor().detach();
                s.ema = Some((avg.affine(d, 0.0)? + weights.affine(1.0 - d, 0.0)?)?);
            }
        }
        Ok(())
    }

    /// Saves the moments as safetensors (`m.<var>` and `v.<var>`), the step and, with the
    /// moving average, the training weights (`train.<var>`; the model file then holds the
    /// averages: save it while they are swapped in).
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut map: HashMap<String, Tensor> = HashMap::new();
        for s in &self.slots {
            map.insert(format!("m.{}", s.name), s.m.clone());
            map.insert(format!("v.{}", s.name), s.v.clone());
            if let Some(other) = &s.ema {
                let training = if self.swapped {
                    other.clone()
                } else {
                    s.var.as_tensor().clone()
                };
                map.insert(format!("{TRAINING_WEIGHTS}{}", s.name), training);
            }
        }
        map.insert(
            "step".into(),
            Tensor::new(&[self.step as u32], &Device::Cpu)?,
        );
        candle_core::safetensors::save(&map, path)
    }

    /// Loads moments and step saved by [`Adam::save`]; fails naming a missing or mis-shaped
    /// tensor. Where the file holds training weights, the variables (loaded from the model
    /// file beside it) are taken as their averages and the training weights set.
    pub fn load(&mut self, path: &Path, device: &Device) -> Result<()> {
        if self.swapped {
            candle_core::bail!("Adam::load: the variables hold the averages; swap them back first");
        }
        let map = candle_core::safetensors::load(path, device)?;
        let get = |key: &str, like: &Tensor| -> Result<Tensor> {
            let t = map.get(key).ok_or_else(|| {
                candle_core::Error::Msg(format!("{}: no tensor {key}", path.display()))
            })?;
            if t.dims() != like.dims() {
                return Err(candle_core::Error::Msg(format!(
                    "{}: {key} has shape {:?}, the model needs {:?}",
                    path.display(),
                    t.dims(),
                    like.dims()
                )));
            }
            t.to_dtype(DType::F32)
        };
        for s in &mut self.slots {
            s.m = get(&format!("m.{}", s.name), s.var.as_tensor())?;
            s.v = get(&format!("v.{}", s.name), s.var.as_tensor())?;
            let key = format!("{TRAINING_WEIGHTS}{}", s.name);
            s.ema = if map.contains_key(&key) {
                let training = get(&key, s.var.as_tensor())?;
                let avg = s.var.as_tensor().detach().copy()?;
                s.var.set(&training)?;
                Some(avg)
            } else {
                None
            };
        }
        let step = map
            .get("step")
            .ok_or_else(|| candle_core::Error::Msg(format!("{}: no step", path.display())))?;
        self.step = step.to_vec1::<u32>()?[0] as usize;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_minimises_a_quadratic_and_its_first_step_is_lr_times_sign() {
        let varmap = VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let w = vb
            .get_with_hints(3, "w", candle_nn::Init::Const(1.0))
            .unwrap();
        let target = Tensor::new(&[3.0f32, -2.0, 0.5], &Device::Cpu).unwrap();
        let mut opt = Adam::new(
            &varmap,
            OptimConfig {
                lr_rest: 0.1,
                ..OptimConfig::default()
            },
        )
        .unwrap();
        let loss = (&w - &target).unwrap().sqr().unwrap().sum_all().unwrap();
        opt.apply(&loss.backward().unwrap()).unwrap();
        // Bias-corrected first step: exactly lr in the direction of -sign(gradient).
        let after: Vec<f32> = w.to_vec1().unwrap();
        for (a, e) in after.iter().zip([1.1f32, 0.9, 0.9]) {
            assert!((a - e).abs() < 1e-6, "{after:?}");
        }
        for _ in 0..500 {
            let loss = (&w - &target).unwrap().sqr().unwrap().sum_all().unwrap();
            opt.apply(&loss.backward().unwrap()).unwrap();
        }
        let end: Vec<f32> = w.to_vec1().unwrap();
        assert!(
            end.iter()
                .zip([3.0f32, -2.0, 0.5])
                .all(|(a, e)| (a - e).abs() < 1e-2),
            "{end:?}"
        );
    }

    #[test]
    fn moments_do_not_keep_the_step_graph_alive() {
        // w's gradient is x^T-like: it records an op on x, which depends on the variable a.
        let varmap = VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let w = vb
            .get_with_hints((2, 2), "w", candle_nn::Init::Const(0.5))
            .unwrap();
        let a = Var::new(&[[1f32, 2.0], [3.0, 4.0]], &Device::Cpu).unwrap();
        let x = a.as_tensor().sqr().unwrap();
        let loss = x.matmul(&w).unwrap().sum_all().unwrap();
        let grads = loss.backward().unwrap();
        let mut opt = Adam::new(&varmap, OptimConfig::default()).unwrap();
        opt.apply(&grads).unwrap();
        for s in &opt.slots {
            for moment in [&s.m, &s.v] {
                let back = moment.sum_all().unwrap().backward().unwrap();
                assert!(
                    back.get(a.as_tensor()).is_none(),
                    "{}: a moment still reaches the forward graph",
                    s.name
                );
            }
        }
    }

    #[test]
    fn the_moving_average_does_not_keep_the_variables_graph() {
        // an average built from the variable itself would record the op and chain every
        // step's average to the one before
        let varmap = VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let w = vb
            .get_with_hints(3, "w", candle_nn::Init::Const(0.5))
            .unwrap();
        let mut opt = Adam::new(
            &varmap,
            OptimConfig {
                ema: 0.9,
                ..OptimConfig::default()
            },
        )
        .unwrap();
        for _ in 0..3 {
            let loss = w.sqr().unwrap().sum_all().unwrap();
            opt.apply(&loss.backward().unwrap()).unwrap();
        }
        for s in &opt.slots {
            let avg = s.ema.as_ref().expect("an average after the first step");
            let back = avg.sum_all().unwrap().backward().unwrap();
            assert!(
                back.get(s.var.as_tensor()).is_none(),
                "{}: the average reaches the variable",
                s.name
            );
        }
    }

    #[test]
    fn step_decay_and_groups() {
        let varmap = VarMap::new();
        let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        vb.get_with_hints(2, "embed.a", candle_nn::Init::Const(0.0))
            .unwrap();
        vb.get_with_hints(2, "b", candle_nn::Init::Const(0.0))
            .unwrap();
        let mut opt = Adam::new(
            &varmap,
            OptimConfig {
                decay_every: 10,
                ..OptimConfig::default()
            },
        )
        .unwrap();
        assert_eq!(opt.learning_rates(), (1e-5, 1e-4));
        opt.step = 25;
        let (e, r) = opt.learning_rates();
        assert!((e - 1e-7).abs() < 1e-18 && (r - 1e-6).abs() < 1e-17);
        assert!(
            opt.slots
                .iter()
                .find(|s| s.name == "embed.a")
                .unwrap()
                .embed
        );
    }
}
