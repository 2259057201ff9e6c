//! Where a blending checkpoint's depth goes wrong, and which branch is to blame: the master
//! pixels with ground truth split by whether their true match lies inside the reference image
//! (`matched`) or not (`unmatched`: on a rectified pinhole rig the left border strip), and for
//! each group the share of the pixels, the AbsRel of the blend's depth, of its monocular branch
//! and of its stereo-only depth, the mean confidence `c`, the share of gross outliers (blend
//! more than 2x too far) and the share of the whole AbsRel the group carries
//! (docs/results.md, "Hints in the place of the truth").
//!
//! `cargo run -p chi-train --example blend_readout -- CHECKPOINT EVERY DATASET...`: every
//! `EVERY`-th frame of each dataset (a checkpoint with `disparity_head = "blend"`).

use candle_core::{Device, Tensor};
use chi_geometry::rig::View;
use chi_train::data::StereoData;
use chi_train::infer::predict;
use chi_train::reprojection::Reprojector;

/// Sums over one group of pixels.
#[derive(Default)]
struct Group {
    pixels: f64,
    blend: f64,
    mono: f64,
    stereo: f64,
    confidence: f64,
    outliers: f64,
}

impl Group {
    fn add(&mut self, gt: f32, blend: f32, mono: f32, stereo: f32, c: f32) {
        let rel = |d: f32| ((d - gt).abs() / gt) as f64;
        self.pixels += 1.0;
        self.blend += rel(blend);
        self.mono += rel(mono);
        self.stereo += rel(stereo);
        self.confidence += c as f64;
        self.outliers += (blend > 2.0 * gt) as u8 as f64;
    }

    fn row(&self, name: &str, all_pixels: f64, all_blend: f64) -> String {
        let n = self.pixels.max(1.0);
        format!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |",
            self.pixels / all_pixels.max(1.0),
            self.blend / n,
            self.mono / n,
            self.stereo / n,
            self.confidence / n,
            self.outliers / n,
            self.blend / all_blend.max(1e-12),
        )
    }
}

fn values(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: blend_readout CHECKPOINT EVERY DATASET...".into());
    }
    let device = Device::Cpu;
    let (_, model, _) = chi_model::checkpoint::load(args[0].as_ref(), &device)?;
    let every: usize = args[1].parse()?;
    println!(
        "| dataset / pixels | share | blend AbsRel | mono AbsRel | stereo AbsRel | mean c | blend > 2x | share of AbsRel |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for dir in &args[2..] {
        let data = StereoData::open(&[dir.into()])?;
        let rep = Reprojector::new(data.rig(), &device)?;
        let (mut matched, mut unmatched) = (Group::default(), Group::default());
        for k in (0..data.len()).step_by(every.max(1)) {
            let batch = data.eval_batch(k, 1, &device)?;
            let out = predict(&model, &batch.master, &batch.reference, Some(&batch.rig))?;
            let readout = out
                .master_readout
                .ok_or("the checkpoint does not blend (disparity_head = \"blend\")")?;
            let (_, inside) = rep.warp(&batch.reference, &batch.gt_depth, View::Master)?;
            let (gt, valid, inside) = (
                values(&batch.gt_depth)?,
                values(&batch.gt_valid)?,
                values(&inside)?,
            );
            let (blend, mono, stereo, c) = (
                values(&out.master_depth)?,
                values(&readout.mono)?,
                values(&readout.depth)?,
                values(&readout.confidence)?,
            );
            for i in 0..gt.len() {
                if valid[i] < 0.5 {
                    continue;
                }
                let group = if inside[i] > 0.5 {
                    &mut matched
                } else {
                    &mut unmatched
                };
                group.add(gt[i], blend[i], mono[i], stereo[i], c[i]);
            }
        }
        let pixels = matched.pixels + unmatched.pixels;
        let blend = matched.blend + unmatched.blend;
        println!(
            "{}",
            matched.row(&format!("{dir} / matched"), pixels, blend)
        );
        println!(
            "{}",
            unmatched.row(&format!("{dir} / unmatched"), pixels, blend)
        );
    }
    Ok(())
}
