//! Seeded initialisation. candle's CPU random generator cannot be seeded, so the model is built
//! through a `VarBuilder` backend that draws every variable's `Init` hint (constant, normal,
//! uniform, Kaiming) from a ChaCha generator seeded by the run's seed, in the order the model
//! asks for them; the model's custom initialisations (orthogonal `U`) are redrawn the same way.

use std::sync::Mutex;

use crate::{ChiConfig, ChiTransformer};
use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::NormalOrUniform;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A `VarBuilder` backend that creates variables in a `VarMap` from a seeded generator.
struct SeededBackend {
    varmap: VarMap,
    rng: Mutex<ChaCha8Rng>,
}

/// A standard normal sample from `rng` (Box-Muller), for seeded weights and test data.
pub fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let (u1, u2): (f64, f64) = (rng.gen_range(f64::MIN_POSITIVE..1.0), rng.gen());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn draw(rng: &mut ChaCha8Rng, init: Init, shape: &Shape) -> Vec<f32> {
    let n = shape.elem_count();
    let uniform = |rng: &mut ChaCha8Rng, lo: f64, hi: f64| -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(lo..hi) as f32).collect()
    };
    match init {
        Init::Const(v) => vec![v as f32; n],
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| (mean + stdev * standard_normal(rng)) as f32)
            .collect(),
        Init::Uniform { lo, up } => uniform(rng, lo, up),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let std = non_linearity.gain() / (fan.for_shape(shape) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => uniform(rng, -(3f64.sqrt()) * std, 3f64.sqrt() * std),
                NormalOrUniform::Normal => (0..n)
                    .map(|_| (std * standard_normal(rng)) as f32)
                    .collect(),
            }
        }
    }
}

impl candle_nn::var_builder::SimpleBackend for SeededBackend {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        if let Some(var) = data.get(name) {
            if var.shape() != &s {
                candle_core::bail!(
                    "variable {name} requested with shape {s:?}, exists with {:?}",
                    var.shape()
                );
            }
            return Ok(var.as_tensor().clone());
        }
        let values = draw(
            &mut self.rng.lock().unwrap_or_else(|e| e.into_inner()),
            h,
            &s,
        );
        let var = Var::from_tensor(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        data.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        let data = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        data.get(name)
            .map(|v| v.as_tensor().clone())
            .ok_or_else(|| candle_core::Error::Msg(format!("no variable {name}")))
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains_key(name)
    }
}

/// One Gram-Schmidt step: subtracts from `v` its projections on the orthonormal `basis`
/// vectors (in order) and returns the norm of what is left.
fn remove_projections(v: &mut [f64], basis: &[Vec<f64>]) -> f64 {
    for q in basis {
        let d: f64 = v.iter().zip(q).map(|(a, b)| a * b).sum();
        v.iter_mut().zip(q).for_each(|(a, b)| *a -= d * b);
    }
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

/// A seeded random orthogonal n x n matrix: Gram-Schmidt on Gaussian columns.
fn orthogonal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut cols: Vec<Vec<f64>> = Vec::with_capacity(n);
    while cols.len() < n {
        let mut c: Vec<f64> = (0..n).map(|_| standard_normal(rng)).collect();
        let norm = remove_projections(&mut c, &cols);
        if norm > 1e-6 {
            cols.push(c.into_iter().map(|a| a / norm).collect());
        }
    }
    (0..n * n).map(|k| cols[k % n][k / n] as f32).collect()
}

/// Whether a tensor is a square orthogonal matrix (to 1e-3).
fn is_orthogonal(t: &Tensor) -> Result<bool> {
    let dims = t.dims();
    if dims.len() != 2 || dims[0] != dims[1] {
        return Ok(false);
    }
    let gram = t.t()?.matmul(t)?;
    let err = (gram - Tensor::eye(dims[0], t.dtype(), t.device())?)?
        .abs()?
        .max_all()?
        .to_scalar::<f32>()?;
    Ok(err < 1e-3)
}

/// Builds a fresh model whose every variable is a function of `seed` alone.
pub fn seeded_model(
    cfg: &ChiConfig,
    seed: u64,
    dev: &Device,
) -> crate::Result<(ChiTransformer, VarMap)> {
    let varmap = VarMap::new();
    let backend = SeededBackend {
        varmap: varmap.clone(),
        rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
    };
    let model = ChiTransformer::new(
        cfg,
        VarBuilder::from_backend(Box::new(backend), DType::F32, dev.clone()),
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(1));
    for ca in model.dcr_blocks().iter().filter_map(|b| b.ca.as_ref()) {
        if let Some((name, value)) = ca.polar().custom_init(dev)? {
            let value = if is_orthogonal(&value)? {
                let n = value.dim(0)?;
                Tensor::from_vec(orthogonal(&mut rng, n), (n, n), dev)?
            } else {
                value
            };
            varmap.data().lock().unwrap_or_else(|e| e.into_inner())[&name].set(&value)?;
        }
    }
    Ok((model, varmap))
}

/// Random `n x n` orthogonal matrix (candle's unseeded normal draw): Gram-Schmidt on the rows
/// of a Gaussian matrix.
pub fn random_orthogonal(n: usize, dev: &candle_core::Device) -> Result<Tensor> {
    let g: Vec<f64> = Tensor::randn(0f64, 1.0, (n, n), &candle_core::Device::Cpu)?
        .flatten_all()?
        .to_vec1()?;
    let mut rows: Vec<Vec<f64>> = g.chunks(n).map(<[f64]>::to_vec).collect();
    for i in 0..n {
        let (done, rest) = rows.split_at_mut(i);
        let row = &mut rest[0];
        let norm = remove_projections(row, done).max(1e-12);
        row.iter_mut().for_each(|a| *a /= norm);
    }
    let flat: Vec<f32> = rows.into_iter().flatten().map(|v| v as f32).collect();
    Tensor::from_vec(flat, (n, n), dev)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights(varmap: &VarMap) -> Vec<(String, Vec<f32>)> {
        let data = varmap.data().lock().unwrap();
        let mut names: Vec<_> = data.keys().cloned().collect();
        names.sort();
        names
            .into_iter()
            .map(|n| {
                (
                    n.clone(),
                    data[&n]
                        .as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1()
                        .unwrap(),
                )
            })
            .collect()
    }

    #[test]
    fn same_seed_same_model_and_orthogonal_u() {
        let dev = Device::Cpu;
        let cfg = crate::presets::micro();
        let (model, a) = seeded_model(&cfg, 9, &dev).unwrap();
        let (_, b) = seeded_model(&cfg, 9, &dev).unwrap();
        let (_, c) = seeded_model(&cfg, 10, &dev).unwrap();
        assert_eq!(weights(&a), weights(&b));
        assert_ne!(weights(&a), weights(&c));
        for block in model.dcr_blocks() {
            if let Some(u) = block.ca.as_ref().and_then(|ca| ca.polar().u()) {
                assert!(is_orthogonal(u).unwrap());
            }
        }
        let v = orthogonal(&mut ChaCha8Rng::seed_from_u64(1), 5);
        assert!(is_orthogonal(&Tensor::from_vec(v, (5, 5), &dev).unwrap()).unwrap());
    }
}
