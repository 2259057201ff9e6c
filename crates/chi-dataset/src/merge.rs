//! Merging shards: folders rendered with `--shard i/n` of the same job into one dataset.

use std::path::{Path, PathBuf};

use crate::writer::ensure_same;
use crate::{Dataset, DatasetError, DatasetWriter};

/// What a merge did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MergeReport {
    /// Frames copied into the output.
    pub copied: usize,
    /// Frames the output already had.
    pub already_present: usize,
    /// Frames no input has (the merged dataset is incomplete without them).
    pub missing: Vec<String>,
}

fn copy_dir(from: &Path, to: &Path) -> Result<(), DatasetError> {
    std::fs::create_dir_all(to).map_err(DatasetError::io(to))?;
    for entry in std::fs::read_dir(from).map_err(DatasetError::io(from))? {
        let entry = entry.map_err(DatasetError::io(from))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if src.is_dir() {
            copy_dir(&src, &dst)?;
        } else {
            std::fs::copy(&src, &dst).map_err(DatasetError::io(&src))?;
        }
    }
    Ok(())
}

/// Copies every frame of every input into `out`. All inputs must hold the same manifest (the
/// first difference is reported with the input's path). Each frame is published atomically.
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<MergeReport, DatasetError> {
    let datasets = inputs
        .iter()
        .map(Dataset::open)
        .collect::<Result<Vec<_>, _>>()?;
    let Some(first) = datasets.first() else {
        return Err(DatasetError::Io {
            path: out.into(),
            source: std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                "no input datasets to merge",
            ),
        });
    };
    for d in &datasets[1..] {
        ensure_same(&d.dir.join("dataset.json"), &d.manifest, &first.manifest).map_err(
            |e| match e {
                DatasetError::Mismatch {
                    field,
                    existing,
                    requested,
                    ..
                } => DatasetError::InputsDiffer {
                    first: first.dir.clone(),
                    other: d.dir.clone(),
                    field,
                    first_value: requested,
                    other_value: existing,
                },
                other => other,
            },
        )?;
    }
    let writer = DatasetWriter::create_or_resume(out, first.manifest.clone())?;
    let mut report = MergeReport {
        copied: 0,
        already_present: 0,
        missing: Vec::new(),
    };
    for frame in &first.manifest.frames {
        if writer.is_done(frame)? {
            report.already_present += 1;
            continue;
        }
        let Some(source) = datasets
            .iter()
            .map(|d| d.dir.join("frames").join(&frame.id))
            .find(|p| p.is_dir())
        else {
            report.missing.push(frame.id.clone());
            continue;
        };
        let partial = out.join("frames").join(format!(".{}.partial", frame.id));
        copy_dir(&source, &partial)?;
        let done = out.join("frames").join(&frame.id);
        std::fs::rename(&partial, &done).map_err(DatasetError::io(&done))?;
        report.copied += 1;
    }
    Ok(report)
}
