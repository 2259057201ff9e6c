//! Where a recording goes: `off`, `save[=PATH]`, `connect[=URL]` or `spawn`, and opening a
//! [`Recording`] for it (saved files are written to `<path>.tmp` and renamed when finished).

use std::path::{Path, PathBuf};
use std::str::FromStr;

use rerun::{RecordingStream, RecordingStreamBuilder};

use crate::RerunError;

/// Destination of a recording, as given to `--rerun`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Log nothing.
    Off,
    /// Write an .rrd file; `None`: the command's default path.
    Save(Option<PathBuf>),
    /// Stream to a running viewer over gRPC; `None`: the default local viewer
    /// (`rerun+http://127.0.0.1:9876/proxy`).
    Connect(Option<String>),
    /// Start a viewer found on `PATH` and stream to it.
    Spawn,
}

impl FromStr for RerunTarget {
    type Err = RerunError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (kind, value) = match s.split_once('=') {
            Some((k, v)) => (k, Some(v)),
            None => (s, None),
        };
        let bad = |problem: &str| RerunError::Target {
            given: s.to_string(),
            problem: problem.to_string(),
        };
        match (kind, value) {
            ("off", None) => Ok(Self::Off),
            ("spawn", None) => Ok(Self::Spawn),
            ("save", None) => Ok(Self::Save(None)),
            ("connect", None) => Ok(Self::Connect(None)),
            ("save" | "connect", Some("")) => Err(bad("the value after '=' is empty")),
            ("save", Some(path)) => Ok(Self::Save(Some(path.into()))),
            ("connect", Some(url)) => Ok(Self::Connect(Some(url.into()))),
            ("off" | "spawn", Some(_)) => Err(bad("'off' and 'spawn' take no value")),
            _ => Err(bad("expected off, save[=PATH], connect[=URL] or spawn")),
        }
    }
}

impl RerunTarget {
    /// Opens a recording of application `app_id`; `default_save` is the file `save` writes when
    /// no path was given.
    pub fn open(&self, app_id: &'static str, default_save: &Path) -> Result<Recording, RerunError> {
        let builder = RecordingStreamBuilder::new(app_id);
        let (stream, save) = match self {
            Self::Off => (RecordingStream::disabled(), None),
            Self::Save(path) => {
                let path = path.clone().unwrap_or_else(|| default_save.to_path_buf());
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(|source| RerunError::Io {
                        path: dir.into(),
                        source,
                    })?;
                }
                let mut tmp = path.clone().into_os_string();
                tmp.push(".tmp");
                let tmp = PathBuf::from(tmp);
                let stream = builder.save(&tmp).map_err(|source| RerunError::Open {
                    target: format!("save={}", tmp.display()),
                    source,
                })?;
                (stream, Some(SavePaths { tmp, path }))
            }
            Self::Connect(url) => {
                let url = url.clone().unwrap_or_else(|| {
                    format!(
                        "rerun+http://127.0.0.1:{}/proxy",
                        rerun::DEFAULT_SERVER_PORT
                    )
                });
                let stream =
                    builder
                        .connect_grpc_opts(url.clone())
                        .map_err(|source| RerunError::Open {
                            target: format!("connect={url}"),
                            source,
                        })?;
                (stream, None)
            }
            Self::Spawn => (
                builder.spawn().map_err(|source| RerunError::Open {
                    target: "spawn".into(),
                    source,
                })?,
                None,
            ),
        };
        Ok(Recording {
            stream,
            save,
            finished: false,
        })
    }
}

/// The temporary and final file of a saved recording.
#[derive(Debug)]
struct SavePaths {
    tmp: PathBuf,
    path: PathBuf,
}

/// An open recording. Log through [`Recording::stream`]; [`Recording::finish`] (or dropping it)
/// flushes, writes the file footer and renames `<path>.tmp` to `<path>`.
#[derive(Debug)]
pub struct Recording {
    /// The stream to log to (disabled for [`RerunTarget::Off`]).
    pub stream: RecordingStream,
    save: Option<SavePaths>,
    finished: bool,
}

impl Recording {
    /// Wraps a stream opened elsewhere (e.g. `RecordingStreamBuilder::memory` in tests).
    pub fn from_stream(stream: RecordingStream) -> Self {
        Self {
            stream,
            save: None,
            finished: false,
        }
    }

    /// The final .rrd path when saving to a file.
    pub fn path(&self) -> Option<&Path> {
        self.save.as_ref().map(|s| s.path.as_path())
    }

    /// Flushes everything, completes the file and moves it into place; returns the saved path.
    pub fn finish(mut self) -> Result<Option<PathBuf>, RerunError> {
        self.complete()
    }

    fn complete(&mut self) -> Result<Option<PathBuf>, RerunError> {
        if self.finished {
            return Ok(None);
        }
        self.finished = true;
        self.stream
            .flush_blocking()
            .map_err(|e| RerunError::Flush(e.to_string()))?;
        let Some(save) = &self.save else {
            return Ok(None);
        };
        // Drops the file sink, whose writer thread then writes the footer and closes the file.
        self.stream.finalize_deferred_sinks();
        std::fs::rename(&save.tmp, &save.path).map_err(|source| RerunError::Io {
            path: save.tmp.clone(),
            source,
        })?;
        Ok(Some(save.path.clone()))
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        if let Err(e) = self.complete() {
            eprintln!("warning: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_form_and_rejects_the_rest() {
        assert_eq!("off".parse::<RerunTarget>().unwrap(), RerunTarget::Off);
        assert_eq!("spawn".parse::<RerunTarget>().unwrap(), RerunTarget::Spawn);
        assert_eq!(
            "save".parse::<RerunTarget>().unwrap(),
            RerunTarget::Save(None)
        );
        assert_eq!(
            "save=a/b.rrd".parse::<RerunTarget>().unwrap(),
            RerunTarget::Save(Some("a/b.rrd".into()))
        );
        assert_eq!(
            "connect".parse::<RerunTarget>().unwrap(),
            RerunTarget::Connect(None)
        );
        let url = "rerun+http://10.0.0.1:9876/proxy";
        assert_eq!(
            format!("connect={url}").parse::<RerunTarget>().unwrap(),
            RerunTarget::Connect(Some(url.into()))
        );
        for bad in ["", "sav", "save=", "off=1", "spawn=x", "viewer"] {
            let e = bad.parse::<RerunTarget>().unwrap_err().to_string();
            assert!(e.contains(&format!("'{bad}'")), "{e}");
        }
    }
}
