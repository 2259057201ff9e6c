//! Times the self-supervised loss of `chi train` alone, phase by phase, on random images and
//! depths of a rectified rig: `cargo run --release -p chi-train --example loss_time --
//! <pinhole|fisheye> <batch> <H> <W> [steps]`. Per step: building the [`Reprojector`], the warp
//! of both views, their photometric errors, their edge-aware smoothness, and the backward of
//! the combined loss to both depths (as in [`chi_train::losses::compute`] with the default
//! config: paper photometric form, smoothness of inverse depth). Prints the median of each
//! phase over the steps after the first, with the allocator tuned as `chi train` tunes it. Run with `RAYON_NUM_THREADS=1` for `chi --threads 1`.

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use chi_geometry::{Camera, StereoRig, View};
use chi_train::losses::{photometric_error, smoothness, LossConfig, SmoothnessOn};
use chi_train::reprojection::Reprojector;

type Error = Box<dyn std::error::Error>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: loss_time <pinhole|fisheye> <batch> <H> <W> [steps]";
    if args.len() < 4 {
        return Err(usage.into());
    }
    let (b, h, w): (usize, usize, usize) = (args[1].parse()?, args[2].parse()?, args[3].parse()?);
    let steps: usize = args.get(4).map_or(Ok(8), |s| s.parse())?;
    chi_nn::runtime::tune_allocator();
    let camera = match args[0].as_str() {
        "pinhole" => Camera::pinhole_hfov(w as u32, h as u32, 90.0)?,
        "fisheye" => Camera::equidistant_fov(w as u32, h as u32, 190.0)?,
        other => return Err(format!("unknown camera {other}; {usage}").into()),
    };
    let rig = StereoRig::new(camera, 0.12);
    let device = Device::Cpu;
    let image = || Tensor::rand(0f32, 1.0, (b, 3, h, w), &device);
    let (master, reference) = (image()?, image()?);
    let depth = || -> candle_core::Result<Var> {
        Var::from_tensor(&Tensor::rand(1.5f32, 4.0, (b, 1, h, w), &device)?)
    };
    let (master_depth, reference_depth) = (depth()?, depth()?);
    let cfg = LossConfig::default();
    let names = [
        "reprojector",
        "warp",
        "photometric",
        "smoothness",
        "backward",
    ];
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
    for step in 0..steps {
        let mut lap = Vec::new();
        let t = Instant::now();
        let rep = Reprojector::new(&rig, &device)?;
        lap.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let (warped_m, valid_m) = rep.warp(&reference, master_depth.as_tensor(), View::Master)?;
        let (warped_r, valid_r) =
            rep.warp(&master, reference_depth.as_tensor(), View::Reference)?;
        lap.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let pe_m = photometric_error(&master, &warped_m, &cfg)?;
        let pe_r = photometric_error(&reference, &warped_r, &cfg)?;
        let weighted = (pe_m.mul(&valid_m)?.affine(cfg.omega, 0.0)?
            + pe_r.mul(&valid_r)?.affine(1.0 - cfg.omega, 0.0)?)?;
        let weight = (valid_m.affine(cfg.omega, 0.0)? + valid_r.affine(1.0 - cfg.omega, 0.0)?)?;
        let photometric = weighted.sum_all()?.div(&(weight.sum_all()? + 1e-6)?)?;
        lap.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let smooth = ((smoothness(
            master_depth.as_tensor(),
            &master,
            SmoothnessOn::InverseDepth,
        )? + smoothness(
            reference_depth.as_tensor(),
            &reference,
            SmoothnessOn::InverseDepth,
        )?)? * 0.5)?;
        lap.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let total = (photometric + smooth.affine(cfg.smoothness, 0.0)?)?;
        let grads = total.backward()?;
        let g = grads
            .get(master_depth.as_tensor())
            .ok_or("no depth gradient")?;
        assert_eq!(g.dtype(), DType::F32);
        lap.push(t.elapsed().as_secs_f64());
        if step > 0 {
            for (all, x) in times.iter_mut().zip(lap) {
                all.push(x);
            }
        }
    }
    let medians: Vec<f64> = times.into_iter().map(median).collect();
    let parts: Vec<String> = names
        .iter()
        .zip(&medians)
        .map(|(n, t)| format!("{n} {:.1} ms", t * 1e3))
        .collect();
    println!(
        "{} {b}x{h}x{w}: loss step {:.1} ms ({})",
        args[0],
        medians.iter().sum::<f64>() * 1e3,
        parts.join(", ")
    );
    Ok(())
}
