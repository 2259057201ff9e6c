//! `chi inspect`'s logging: one dataset frame, the attention of the inspected queries and
//! their curves, with the attention blueprint (the model run is `chi_train::inspect`).

use chi_dataset::Dataset;
use chi_model::{ChiConfig, Introspection};

use crate::attention::{attention_blueprint, log_attention};
use crate::dataset::{log_frame, log_rig, send_blueprint, DatasetLogOptions, FRAME_TIMELINE};
use crate::RerunError;

/// Logs frame `frame_index` of `dataset`, the attention traces `intro` of a model of config
/// `cfg` run on it (`chi_train::inspect::inspect_frame`) and the curves, with the attention
/// blueprint.
pub fn log_inspection(
    rec: &rerun::RecordingStream,
    cfg: &ChiConfig,
    dataset: &Dataset,
    frame_index: usize,
    intro: &Introspection,
) -> Result<(), RerunError> {
    let rig = dataset.manifest.rig;
    let frame = dataset.frame(frame_index).ok_or_else(|| {
        RerunError::Input(format!(
            "{}: the dataset has no frame {frame_index}",
            dataset.dir.display()
        ))
    })?;
    send_blueprint(rec, attention_blueprint(&rig, intro))?;
    log_rig(rec, &rig)?;
    rec.set_time_sequence(FRAME_TIMELINE, frame.index as i64);
    log_frame(
        rec,
        dataset,
        frame,
        DatasetLogOptions::default().point_stride,
    )?;
    log_attention(rec, intro, cfg, &rig)
}
