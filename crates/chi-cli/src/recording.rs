//! What every logging command prints about its saved Rerun recording.

use std::path::PathBuf;

/// Prints where a saved recording is and how to open it (nothing when it was not saved).
pub fn report_saved(saved: Option<PathBuf>) {
    if let Some(path) = saved {
        println!(
            "wrote {}; open it with: rerun {}",
            path.display(),
            path.display()
        );
    }
}
