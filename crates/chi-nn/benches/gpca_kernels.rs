//! The fused GPCA kernels against their composed candle versions, forward + backward of
//! `sum(w * f(...))`: curve scores of a `small` grid (16 x 16 tokens, 256 x 256 input) and
//! of the paper's KITTI grid (22 x 76 tokens, 352 x 1216), and the gated mix of a batch of
//! 4 with 2 modes on the `small` grid.
//!
//! `RAYON_NUM_THREADS=1 cargo bench -p chi-nn --bench gpca_kernels`

use candle_core::{Device, Result, Tensor, Var};
use chi_nn::gpca::{curve_scores, curve_scores_composed, gated_mix, gated_mix_composed};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

mod support;
use support::step;

fn kernels(c: &mut Criterion) {
    let dev = Device::Cpu;
    let var = |t: Result<Tensor>| Var::from_tensor(&t.expect("tensor")).expect("var");
    let mut group = c.benchmark_group("gpca_kernels");
    group.sample_size(10);
    type Kernel = Box<dyn Fn(&[Tensor]) -> Result<Tensor>>;
    for grid in [(16, 16), (22, 76)] {
        let n = grid.0 * grid.1;
        let v = [var(Tensor::randn(0f32, 0.1, (n, 6), &dev))];
        let w = Tensor::randn(0f32, 1.0, (n, n), &dev).expect("weights");
        let cases: [(&str, Kernel); 2] = [
            (
                "curve_scores_fused",
                Box::new(move |t| curve_scores(&t[0], grid)),
            ),
            (
                "curve_scores_composed",
                Box::new(move |t| curve_scores_composed(&t[0], grid)),
            ),
        ];
        for (name, f) in cases {
            group.bench_function(
                BenchmarkId::new(name, format!("{}x{}", grid.0, grid.1)),
                |b| b.iter(|| step(&f, &v, &w)),
            );
        }
    }
    let inputs = [
        var(Tensor::rand(0f32, 1.0, (4, 2, 256, 256), &dev)),
        var(Tensor::rand(0f32, 1.0, (4, 256, 256), &dev)),
        var(Tensor::new(&[0.7f32], &dev)),
    ];
    let w = Tensor::randn(0f32, 1.0, (4, 2, 256, 256), &dev).expect("weights");
    let cases: [(&str, Kernel); 2] = [
        (
            "gated_mix_fused",
            Box::new(|t| gated_mix(&t[0], &t[1], &t[2])),
        ),
        (
            "gated_mix_composed",
            Box::new(|t| gated_mix_composed(&t[0], &t[1], &t[2])),
        ),
    ];
    for (name, f) in cases {
        group.bench_function(BenchmarkId::new(name, "4x2x256x256"), |b| {
            b.iter(|| step(&f, &inputs, &w))
        });
    }
    group.finish();
}

criterion_group!(benches, kernels);
criterion_main!(benches);
