//! Forward and forward+backward time per stereo pair: `small` at 256x256 and `chit8` at
//! 352x1216 (inference forward only). Throughput is reported in FLOP/s using the analytic
//! estimate of [`chi_model::ModelInfo`] (backward counted as twice the forward).
//!
//! `cargo bench -p chi-model --bench model -- small` runs the small preset only; the chit8
//! group takes minutes per sample on a laptop-class CPU.

use candle_core::{Device, Tensor};
use chi_model::{presets, ChiConfig, ChiTransformer, ModelInfo};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

/// Model (trainable, or frozen for inference), info and one random pair for `cfg` at `h x w`.
fn setup(
    cfg: &ChiConfig,
    h: usize,
    w: usize,
    frozen: bool,
) -> (ChiTransformer, ModelInfo, Tensor, Tensor) {
    let dev = Device::Cpu;
    let (model, varmap) = ChiTransformer::fresh(cfg, &dev).expect("model");
    let model = if frozen {
        ChiTransformer::frozen(cfg, &varmap, &dev).expect("frozen")
    } else {
        model
    };
    let info = ModelInfo::new(cfg, Some([h, w])).expect("info");
    eprintln!("{info}");
    let a = Tensor::rand(0f32, 1.0, (1, 3, h, w), &dev).expect("image");
    let b = Tensor::rand(0f32, 1.0, (1, 3, h, w), &dev).expect("image");
    (model, info, a, b)
}

fn small(c: &mut Criterion) {
    let (model, info, a, b) = setup(&presets::small(), 256, 256, false);
    let mut g = c.benchmark_group("small_256x256");
    g.sample_size(10);
    g.throughput(Throughput::Elements(info.flops_per_pair as u64));
    g.bench_function("forward_pair", |bench| {
        bench.iter(|| model.forward(&a, &b).expect("forward"))
    });
    g.throughput(Throughput::Elements(3 * info.flops_per_pair as u64));
    g.bench_function("forward_backward_pair", |bench| {
        bench.iter(|| {
            let out = model.forward(&a, &b).expect("forward");
            let loss = (out.master_depth.mean_all().expect("mean")
                + out
                    .reference_depth
                    .expect("reference")
                    .mean_all()
                    .expect("mean"))
            .expect("loss");
            loss.backward().expect("backward")
        })
    });
    g.finish();
}

fn chit8(c: &mut Criterion) {
    let (model, info, a, b) = setup(&presets::chit8(), 352, 1216, true);
    let mut g = c.benchmark_group("chit8_352x1216");
    g.sample_size(10);
    g.throughput(Throughput::Elements(info.flops_inference as u64));
    g.bench_function("forward_master_only", |bench| {
        bench.iter(|| model.forward_master_only(&a, &b).expect("forward"))
    });
    g.finish();
}

criterion_group!(benches, small, chit8);
criterion_main!(benches);
