//! Training in the Rerun viewer: every loss term, learning rates and the gradient norm as time
//! series on the `step` timeline; per DCR layer sigmoid(g), |tau|, U's orthogonality error and
//! the |Lambda_i| spectra; validation AbsRel; and at validation time the predicted depth beside
//! the ground truth, the error map and the heat map of the last DCR block.

use chi_train::data::Batch;
use chi_train::train::{LogLine, TrainObserver};
use rerun::RecordingStream;

/// Logs training to a recording stream.
pub struct RerunTrainLog {
    rec: RecordingStream,
}

impl RerunTrainLog {
    /// Logs to `rec`, first sending a blueprint: loss, learning-rate, gradient and validation
    /// curves beside the per-layer parameters and the validation images.
    pub fn new(rec: RecordingStream) -> Self {
        use rerun::blueprint::{Blueprint, Grid, Horizontal, Spatial2DView, TimeSeriesView};
        let series =
            |name: &str, origin: &str| TimeSeriesView::new(name).with_origin(origin).into();
        let image = |name: &str| {
            Spatial2DView::new(name)
                .with_origin(format!("/val/prediction/{name}"))
                .into()
        };
        let blueprint = Blueprint::new(Horizontal::new([
            Grid::new([
                series("losses", "/train/loss"),
                series("learning rates", "/train/lr"),
                series("gradient norm", "/train/grad_norm"),
                series("validation AbsRel", "/val"),
                series("DCR layers", "/train"),
            ])
            .with_grid_columns(2)
            .into(),
            Grid::new([
                image("depth"),
                image("ground_truth"),
                image("abs_rel_error"),
                image("heat"),
            ])
            .with_grid_columns(2)
            .into(),
        ]));
        if let Err(e) = crate::dataset::send_blueprint(&rec, blueprint) {
            log::warn!("rerun: training blueprint: {e}");
        }
        Self { rec }
    }

    fn scalar(&self, path: &str, value: f64) {
        if let Err(e) = self.rec.log(path, &rerun::Scalars::single(value)) {
            log::warn!("rerun: {path}: {e}");
        }
    }

    /// Per-layer GPCA and polarized-attention parameters of `model`.
    fn layers(&self, model: &chi_model::ChiTransformer) -> candle_core::Result<()> {
        let first = |t: candle_core::Tensor| -> candle_core::Result<f64> {
            Ok(t.flatten_all()?.to_vec1::<f32>()?[0] as f64)
        };
        for (j, block) in model.dcr_blocks().iter().enumerate() {
            let Some(ca) = block.ca.as_ref() else {
                continue;
            };
            if let Some(g) = ca.gpca().gate()? {
                self.scalar(&format!("train/dcr{j}/sigmoid_g"), first(g)?);
            }
            if let Some(t) = ca.gpca().tau()? {
                self.scalar(&format!("train/dcr{j}/abs_tau"), first(t)?);
            }
            if let Some(u) = ca.polar().u() {
                let d = u.dim(0)?;
                let err = (u.t()?.matmul(u)?
                    - candle_core::Tensor::eye(d, u.dtype(), u.device())?)?
                .sqr()?
                .sum_all()?
                .sqrt()?;
                self.scalar(
                    &format!("train/dcr{j}/u_orthogonality_error"),
                    err.to_scalar::<f32>()? as f64,
                );
            }
            if let Some(l) = ca.polar().lambdas()? {
                for m in 0..l.dim(0)? {
                    let mut spectrum: Vec<f32> = l.get(m)?.to_vec1()?;
                    spectrum.sort_by(|a, b| b.total_cmp(a));
                    let chart = rerun::BarChart::new(spectrum);
                    self.rec
                        .log(format!("train/dcr{j}/lambda_spectrum/mode{m}"), &chart)
                        .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
                }
            }
        }
        Ok(())
    }

    fn depth(&self, path: &str, t: &candle_core::Tensor) -> candle_core::Result<()> {
        let (_, _, h, w) = t.dims4()?;
        let values: Vec<f32> = t.narrow(0, 0, 1)?.flatten_all()?.to_vec1()?;
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let image = rerun::DepthImage::from_data_type_and_bytes(
            bytes,
            [w as u32, h as u32],
            rerun::ChannelDatatype::F32,
        )
        .with_meter(1.0)
        .with_colormap(rerun::components::Colormap::Turbo);
        self.rec
            .log(path, &image)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))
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

    fn on_model(&mut self, step: usize, model: &chi_model::ChiTransformer) {
        self.rec.set_time_sequence("step", step as i64);
        if let Err(e) = self.layers(model) {
            log::warn!("rerun: layer parameters at step {step}: {e}");
        }
    }

    fn on_validation(&mut self, step: usize, abs_rel: f64) {
        self.rec.set_time_sequence("step", step as i64);
        self.scalar("val/abs_rel", abs_rel);
    }

    fn on_curves(&mut self, step: usize, blocks: &[chi_train::curve_metrics::BlockCurves]) {
        self.rec.set_time_sequence("step", step as i64);
        for b in blocks {
            let j = b.block;
            self.scalar(
                &format!("val/curves/dcr{j}/combined_recall"),
                b.combined_recall,
            );
            if let Some(v) = b.positional_recall {
                self.scalar(&format!("val/curves/dcr{j}/positional_recall"), v);
            }
            if let Some(v) = b.curve_error {
                self.scalar(&format!("val/curves/dcr{j}/curve_error"), v);
            }
            self.scalar(
                &format!("val/curves/dcr{j}/queries_without_curve"),
                b.queries_without_curve as f64,
            );
        }
    }

    fn on_prediction(&mut self, step: usize, batch: &Batch, output: &chi_model::ChiOutput) {
        self.rec.set_time_sequence("step", step as i64);
        let logged = (|| -> candle_core::Result<()> {
            self.depth("val/prediction/depth", &output.master_depth)?;
            self.depth("val/prediction/ground_truth", &batch.gt_depth)?;
            let err = ((&output.master_depth - &batch.gt_depth)?.abs()?
                / batch.gt_depth.clamp(1e-3, f32::INFINITY as f64)?)?
            .mul(&batch.gt_valid)?;
            self.depth("val/prediction/abs_rel_error", &err)?;
            self.depth("val/prediction/heat", &output.last_heat)
        })();
        if let Err(e) = logged {
            log::warn!("rerun: validation images at step {step}: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use rerun::log::{Chunk, LogMsg};
    use rerun::{RecordingStreamBuilder, StoreKind};

    use super::*;

    #[test]
    fn training_log_has_every_promised_entity() {
        let (rec, storage) = RecordingStreamBuilder::new("chi-train-test")
            .memory()
            .unwrap();
        let mut log = RerunTrainLog::new(rec.clone());
        let cfg = chi_model::presets::micro();
        let (model, _) = chi_model::init::seeded_model(&cfg, 1, &candle_core::Device::Cpu).unwrap();
        let terms = [
            "total",
            "photometric",
            "smoothness",
            "orthogonality",
            "lambda",
            "supervised",
        ];
        let line = LogLine {
            step: 3,
            terms: terms.iter().map(|t| (t.to_string(), 0.5)).collect(),
            lr: (1e-5, 1e-4),
            grad_norm: 2.0,
        };
        log.on_step(&line);
        log.on_model(3, &model);
        log.on_validation(3, 0.25);
        log.on_curves(
            3,
            &[chi_train::curve_metrics::BlockCurves {
                block: 0,
                queries: 4,
                positional_recall: Some(0.5),
                combined_recall: 0.4,
                uniform_recall: 0.1,
                curve_error: Some(0.2),
                queries_without_curve: 1,
                matches_on_curve: Some(1.0),
            }],
        );
        rec.flush_blocking().unwrap();
        let msgs = storage.take();
        assert!(
            msgs.iter()
                .any(|m| matches!(m, LogMsg::ArrowMsg(id, _) if id.kind() == StoreKind::Blueprint)),
            "a blueprint was sent"
        );
        let paths: BTreeSet<String> = msgs
            .iter()
            .filter_map(|m| match m {
                LogMsg::ArrowMsg(id, msg) if id.kind() == StoreKind::Recording => {
                    Some(Chunk::from_arrow_msg(msg).unwrap())
                }
                _ => None,
            })
            .map(|c| c.entity_path().to_string())
            .collect();
        let mut expected: Vec<String> = terms.iter().map(|t| format!("/train/loss/{t}")).collect();
        expected.extend(
            [
                "/train/lr/embed",
                "/train/lr/rest",
                "/train/grad_norm",
                "/val/abs_rel",
                "/val/curves/dcr0/combined_recall",
                "/val/curves/dcr0/positional_recall",
                "/val/curves/dcr0/curve_error",
                "/val/curves/dcr0/queries_without_curve",
            ]
            .map(String::from),
        );
        for j in 0..model.dcr_blocks().len() {
            for name in [
                "sigmoid_g",
                "abs_tau",
                "u_orthogonality_error",
                "lambda_spectrum/mode0",
                "lambda_spectrum/mode1",
            ] {
                expected.push(format!("/train/dcr{j}/{name}"));
            }
        }
        for path in &expected {
            assert!(paths.contains(path), "{path} missing from {paths:?}");
        }
    }
}
