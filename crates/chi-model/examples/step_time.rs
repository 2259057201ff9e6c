//! Times training steps (forward of both views + backward, no optimiser update unless
//! `--adam`) or, with `--inference`, master-only forwards, and prints the model summary:
//! `cargo run --example step_time -- <preset> <batch> <H> <W> [steps] [--inference]
//! [--adam] [--fisheye-keys FOV] [--dump DIR] [--default-malloc]`. `<preset>` may also be a checkpoint folder
//! (its `config.json`, e.g. a `chi train` run's `last`), to time the model a run trains. The
//! loss is
//! `mean(master depth) + mean(reference depth) + L_o + L_Lambda` (paper regularisers).
//!
//! - `--fisheye-keys FOV`: the attention's keys masked to the image circle of an equidistant
//!   fisheye of `FOV` degrees at the input size (`chi_geometry::Camera::patch_mask`, as `chi
//!   train` masks a fisheye reference view's keys), so that the step is the one a fisheye run
//!   trains.
//! - `--default-malloc`: skip [`chi_nn::runtime::tune_allocator`] (called otherwise).
//! - `--adam`: also an Adam update per step (two groups as in the paper: `embed.*` at lr
//!   1e-5, the rest at 1e-4, no weight decay).
//! - `--dump DIR`: during step 0, before any update, write what
//!   `benches/small_step.py --check DIR` compares against PyTorch: the fresh weights
//!   ([`chi_model::checkpoint::save`]: `model.safetensors`, `config.json`), `io.safetensors`
//!   (inputs `master`, `reference`; outputs `master_depth`, `reference_depth`, `last_heat`;
//!   scalars `loss`, `orthogonality`, `lambda`) and `grads.safetensors` (the gradient of
//!   every variable, under the variable's name).
//!
//! After the steps it prints the median of the steps after the first (the first warms up).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use chi_model::{
    presets, regularization, ChiOutput, ChiTransformer, ModelInfo, ParamGroups, Regularization,
    RegularizerForm,
};

type Error = Box<dyn std::error::Error>;

/// Command line: positional `<preset> <batch> <H> <W> [steps]` and the options above.
struct Args {
    positional: Vec<String>,
    inference: bool,
    adam: bool,
    default_malloc: bool,
    fisheye_keys: Option<f64>,
    dump: Option<PathBuf>,
}

impl Args {
    fn parse() -> Result<Self, Error> {
        let mut args = Self {
            positional: Vec::new(),
            inference: false,
            adam: false,
            default_malloc: false,
            fisheye_keys: None,
            dump: None,
        };
        let mut it = std::env::args().skip(1);
        while let Some(a) = it.next() {
            match a.as_str() {
                "--inference" => args.inference = true,
                "--adam" => args.adam = true,
                "--default-malloc" => args.default_malloc = true,
                "--dump" => args.dump = Some(it.next().ok_or("--dump needs a directory")?.into()),
                "--fisheye-keys" => {
                    let fov = it
                        .next()
                        .ok_or("--fisheye-keys needs a field of view in degrees")?;
                    args.fisheye_keys = Some(fov.parse()?);
                }
                s if s.starts_with("--") => return Err(format!("unknown option {s}").into()),
                _ => args.positional.push(a),
            }
        }
        Ok(args)
    }

    /// Positional argument `i`, or `default`.
    fn get(&self, i: usize, default: &str) -> String {
        self.positional
            .get(i)
            .cloned()
            .unwrap_or_else(|| default.to_string())
    }
}

/// The paper's two Adam groups (`embed.*` at 1e-5, the rest at 1e-4), no weight decay.
fn adam(varmap: &VarMap) -> Result<[AdamW; 2], Error> {
    let groups = ParamGroups::split(varmap);
    let make = |vars, lr| {
        let params = ParamsAdamW {
            lr,
            weight_decay: 0.0,
            ..Default::default()
        };
        AdamW::new(vars, params)
    };
    Ok([make(groups.embed, 1e-5)?, make(groups.rest, 1e-4)?])
}

/// The key validity `(batch, N)` of an equidistant fisheye of `fov` degrees at `size`: a key
/// is valid where its patch centre sees a ray.
fn fisheye_keys(
    cfg: &chi_model::ChiConfig,
    fov: f64,
    batch: usize,
    [h, w]: [usize; 2],
    dev: &Device,
) -> Result<Tensor, Error> {
    let camera = chi_geometry::Camera::equidistant_fov(w as u32, h as u32, fov)?;
    let patch = cfg.patch_size();
    let valid = camera
        .patch_mask((h / patch, w / patch), patch)
        .ok_or("a fisheye camera has a patch mask")?;
    let mask = chi_model::tokens::key_validity(&valid, dev)?;
    Ok(mask.unsqueeze(0)?.repeat((batch, 1))?)
}

/// The training loss of the example: both depth means plus the regularisers.
fn loss(out: &ChiOutput, reg: &Regularization) -> Result<Tensor, Error> {
    let reference = out.reference_depth.as_ref().ok_or("no reference depth")?;
    Ok((out.master_depth.mean_all()? + reference.mean_all()? + &reg.orthogonality + &reg.lambda)?)
}

/// Writes the `--dump` files (see the module doc) into `dir`.
fn dump(
    dir: &Path,
    varmap: &VarMap,
    inputs: [&Tensor; 2],
    out: &ChiOutput,
    reg: &Regularization,
    loss: &Tensor,
    grads: &GradStore,
) -> Result<(), Error> {
    let reference = out.reference_depth.as_ref().ok_or("no reference depth")?;
    let io: HashMap<&str, Tensor> = HashMap::from([
        ("master", inputs[0].clone()),
        ("reference", inputs[1].clone()),
        ("master_depth", out.master_depth.clone()),
        ("reference_depth", reference.clone()),
        ("last_heat", out.last_heat.clone()),
        ("loss", loss.clone()),
        ("orthogonality", reg.orthogonality.clone()),
        ("lambda", reg.lambda.clone()),
    ]);
    candle_core::safetensors::save(&io, dir.join("io.safetensors"))?;
    let data = varmap.data().lock().map_err(|_| "poisoned VarMap lock")?;
    let g: HashMap<&str, Tensor> = data
        .iter()
        .filter_map(|(name, var)| grads.get(var).map(|g| (name.as_str(), g.clone())))
        .collect();
    candle_core::safetensors::save(&g, dir.join("grads.safetensors"))?;
    println!(
        "dumped weights, io and {} of {} gradients to {}",
        g.len(),
        data.len(),
        dir.display()
    );
    Ok(())
}

/// `forward F s, backward B s[, adam A s], total T s`.
fn format_times(t: &[f64; 4], adam: bool) -> String {
    let adam = if adam {
        format!(", adam {:.3} s", t[2])
    } else {
        String::new()
    };
    format!(
        "forward {:.3} s, backward {:.3} s{adam}, total {:.3} s",
        t[0], t[1], t[3]
    )
}

fn main() -> Result<(), Error> {
    let args = Args::parse()?;
    if !args.default_malloc {
        println!("allocator tuned: {}", chi_nn::runtime::tune_allocator());
    }
    let preset = args.get(0, "small");
    let cfg = if Path::new(&preset).is_dir() {
        chi_model::checkpoint::load_config(Path::new(&preset))?
    } else {
        presets::preset(&preset)?
    };
    let batch: usize = args.get(1, "4").parse()?;
    let h: usize = args.get(2, "256").parse()?;
    let w: usize = args.get(3, "256").parse()?;
    let steps: usize = args.get(4, "3").parse()?;
    let info = ModelInfo::new(&cfg, Some([h, w]))?;
    println!("{info}");
    let dev = Device::Cpu;
    let (model, varmap) = ChiTransformer::fresh(&cfg, &dev)?;
    let model = if args.inference {
        ChiTransformer::frozen(&cfg, &varmap, &dev)?
    } else {
        model
    };
    if let Some(dir) = &args.dump {
        chi_model::checkpoint::save(dir, &cfg, &varmap)?;
    }
    let mut opt = args.adam.then(|| adam(&varmap)).transpose()?;
    let a = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    let b = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    let key_valid = args
        .fisheye_keys
        .map(|fov| fisheye_keys(&cfg, fov, batch, [h, w], &dev))
        .transpose()?;
    let opts = chi_model::ForwardOptions {
        key_valid: key_valid.as_ref(),
        both_views: true,
        ..Default::default()
    };
    // per step: forward, backward, Adam, total seconds (inference: forward = total)
    let mut times: Vec<[f64; 4]> = Vec::with_capacity(steps);
    for step in 0..steps {
        let t0 = Instant::now();
        if args.inference {
            model.forward_master_only(&a, &b)?;
            let s = t0.elapsed().as_secs_f64();
            let gflops = batch as f64 * info.flops_inference / s / 1e9;
            println!("step {step}: inference forward {s:.3} s ({gflops:.1} GFLOP/s)");
            times.push([s, 0.0, 0.0, s]);
            continue;
        }
        let out = model.forward_with(&a, &b, &opts)?;
        let reg = regularization(&model, RegularizerForm::Paper)?;
        let loss = loss(&out, &reg)?;
        let t1 = Instant::now();
        let grads = loss.backward()?;
        let t2 = Instant::now();
        if let (Some(dir), 0) = (&args.dump, step) {
            dump(dir, &varmap, [&a, &b], &out, &reg, &loss, &grads)?;
        }
        let t3 = Instant::now();
        if let Some(opt) = opt.as_mut() {
            opt.iter_mut().try_for_each(|o| o.step(&grads))?;
        }
        let [f, bw, ad] = [t1 - t0, t2 - t1, t3.elapsed()].map(|d| d.as_secs_f64());
        times.push([f, bw, ad, f + bw + ad]);
        println!("step {step}: {}", format_times(&times[step], opt.is_some()));
    }
    if times.len() > 1 {
        let median = |i: usize| {
            let mut col: Vec<f64> = times[1..].iter().map(|t| t[i]).collect();
            col.sort_by(f64::total_cmp);
            col[col.len() / 2]
        };
        let m = [0, 1, 2, 3].map(median);
        let n = times.len() - 1;
        if args.inference {
            println!("median of steps 1-{n}: inference forward {:.3} s", m[3]);
        } else {
            println!("median of steps 1-{n}: {}", format_times(&m, opt.is_some()));
        }
    }
    Ok(())
}
