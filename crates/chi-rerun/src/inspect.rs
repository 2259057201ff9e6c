//! `chi inspect`'s logging: one dataset frame, the attention of the inspected queries and
//! their curves, with the attention blueprint (the model run is `chi_train::inspect`).

use chi_dataset::Dataset;
use chi_model::ChiConfig;
use chi_train::inspect::FrameInspection;

use crate::attention::{attention_blueprint, log_attention};
use crate::dataset::{log_frame, log_rig, send_blueprint, DatasetLogOptions, FRAME_TIMELINE};
use crate::RerunError;

/// Logs the frame of `inspection` (a run of a model of config `cfg` on `dataset`,
/// `chi_train::inspect::inspect_frame`), the attention traces of its queries and the curves,
/// with the attention blueprint.
pub fn log_inspection(
    rec: &rerun::RecordingStream,
    cfg: &ChiConfig,
    dataset: &Dataset,
    inspection: &FrameInspection,
) -> Result<(), RerunError> {
    let (frame, intro) = (&inspection.frame, &inspection.intro);
    let pair = &dataset.pair;
    send_blueprint(rec, attention_blueprint(&dataset.manifest.rig, pair, intro))?;
    log_rig(rec, &dataset.manifest.rig)?;
    rec.set_time_sequence(FRAME_TIMELINE, frame.index as i64);
    log_frame(
        rec,
        dataset,
        frame,
        DatasetLogOptions::default().point_stride,
    )?;
    log_attention(rec, intro, cfg, &dataset.rig, pair, &inspection.calibrated)
}
