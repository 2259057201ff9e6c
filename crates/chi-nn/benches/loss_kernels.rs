//! The training loss's fused CPU kernels against their composed candle versions, forward +
//! backward of `sum(w * f(...))`, at a training batch (4 x 3 x 64 x 192, the CPU experiments)
//! and at 4 x 3 x 256 x 256: the bilinear sampler (image and coordinate gradients) and the
//! 3x3 SSIM map (gradients of both images).
//!
//! `RAYON_NUM_THREADS=1 cargo bench -p chi-nn --bench loss_kernels`

use candle_core::{Device, Result, Tensor, Var};
use chi_nn::grid_sample::{bilinear, bilinear_composed};
use chi_nn::ssim::{ssim, ssim_composed};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

mod support;
use support::step;

type Inputs = Vec<Var>;

fn kernels(c: &mut Criterion) {
    let dev = Device::Cpu;
    let mut group = c.benchmark_group("loss_kernels");
    group.sample_size(20);
    for (h, w) in [(64, 192), (256, 256)] {
        let size = format!("4x3x{h}x{w}");
        let var = |t: Tensor| Var::from_tensor(&t).expect("var");
        let image = var(Tensor::rand(0f32, 1.0, (4, 3, h, w), &dev).expect("image"));
        let other = var(Tensor::rand(0f32, 1.0, (4, 3, h, w), &dev).expect("image"));
        // Sample points: the pixel grid shifted by a disparity-like offset and a little noise.
        let shift = |n: usize, by: f32| {
            Tensor::rand(-by, by, (4, 1, h, w), &dev).and_then(|noise| {
                let grid = Tensor::arange(0f32, n as f32, &dev)?;
                let grid = if n == w {
                    grid.reshape((1, 1, 1, w))?
                } else {
                    grid.reshape((1, 1, h, 1))?
                };
                noise.broadcast_add(&grid)
            })
        };
        let x = var(shift(w, 8.0).expect("x"));
        let y = var(shift(h, 0.5).expect("y"));
        let weights = Tensor::randn(0f32, 1.0, (4, 3, h, w), &dev).expect("weights");
        let sampler_inputs = vec![image.clone(), x, y];
        let ssim_inputs = vec![image, other];
        type Kernel = fn(&[Tensor]) -> Result<Tensor>;
        let cases: [(&str, Kernel, &Inputs); 4] = [
            (
                "bilinear_fused",
                |t| Ok(bilinear(&t[0], &t[1], &t[2])?.0),
                &sampler_inputs,
            ),
            (
                "bilinear_composed",
                |t| Ok(bilinear_composed(&t[0], &t[1], &t[2])?.0),
                &sampler_inputs,
            ),
            ("ssim_fused", |t| ssim(&t[0], &t[1]), &ssim_inputs),
            (
                "ssim_composed",
                |t| ssim_composed(&t[0], &t[1]),
                &ssim_inputs,
            ),
        ];
        for (name, f, inputs) in cases {
            group.bench_function(BenchmarkId::new(name, &size), |b| {
                b.iter(|| step(&f, inputs, &weights))
            });
        }
    }
    group.finish();
}

criterion_group!(benches, kernels);
criterion_main!(benches);
