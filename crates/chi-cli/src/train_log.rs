//! Training in the Rerun viewer: every loss term, learning rates and the gradient norm as time
//! series on the `step` timeline, validation AbsRel, and at validation time the predicted depth
//! beside the ground truth, the error map and the heat map of the last DCR block.

use chi_rerun::rerun::{self, RecordingStream};
use chi_train::data::Batch;
use chi_train::train::{LogLine, TrainObserver};

/// Logs training to a recording stream.
pub struct RerunTrainLog {
    rec: RecordingStream,
}

impl RerunTrainLog {
    /// Logs to `rec`.
    pub fn new(rec: RecordingStream) -> Self {
        Self { rec }
    }

    fn scalar(&self, path: &str, value: f64) {
        if let Err(e) = self.rec.log(path, &rerun::Scalars::single(value)) {
            log::warn!("rerun: {path}: {e}");
        }
    }

    fn depth(&self, path: &str, t: &candle_core::Tensor) -> candle_core::Result<()> {
        let (_, _, h, w) = t.dims4()?;
        let values: Vec<f32> = t.narrow(0, 0, 1)?.flatten_all()?.to_vec1()?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let image = rerun::DepthImage::from_data_type_and_bytes(bytes, [w as u32, h as u32], rerun::ChannelDatatype::F32)
            .with_meter(1.0)
            .with_colormap(rerun::components::Colormap::Turbo);
        self.rec.log(path, &image).map_err(|e| candle_core::Error::Msg(e.to_string()))
    }
}

impl TrainObserver for RerunTrainLog {
    fn on_step(&mut self, line: &LogLine) {
        self.rec.set_time_sequence("step", line.step as i64);
        for (name, value) in &line.terms {
            self.scalar(&format!("train/loss/{name}"), *value as f64);
        }
        self.scalar("train/lr/embed", line.lr.0);
        self.scalar("train/lr/rest", line.lr.1);
        self.scalar("train/grad_norm", line.grad_norm as f64);
    }

    fn on_validation(&mut self, step: usize, abs_rel: f64) {
        self.rec.set_time_sequence("step", step as i64);
        self.scalar("val/abs_rel", abs_rel);
    }

    fn on_prediction(&mut self, step: usize, batch: &Batch, output: &chi_model::ChiOutput) {
        self.rec.set_time_sequence("step", step as i64);
        let logged = (|| -> candle_core::Result<()> {
            self.depth("val/prediction/depth", &output.master_depth)?;
            self.depth("val/prediction/ground_truth", &batch.gt_depth)?;
            let err = ((&output.master_depth - &batch.gt_depth)?.abs()? / batch.gt_depth.clamp(1e-3, f32::INFINITY as f64)?)?.mul(&batch.gt_valid)?;
            self.depth("val/prediction/abs_rel_error", &err)?;
            self.depth("val/prediction/heat", &output.last_heat)
        })();
        if let Err(e) = logged {
            log::warn!("rerun: validation images at step {step}: {e}");
        }
    }
}
