//! Which candle device a command runs on: `--device auto|cpu|cuda|cuda:N`.
//!
//! CUDA needs a build with the `cuda` cargo feature (`cargo build --release -p chi-cli
//! --features cuda`); asking for it in a CPU-only build, or for a GPU index that does not
//! exist, is an error that says so, never a silent fallback. `auto` takes GPU 0 when the
//! build has CUDA and a GPU is present, the CPU otherwise.

use std::fmt;
use std::str::FromStr;

use candle_core::Device;

/// A device as a user names it on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// GPU 0 when available (CUDA build and a GPU present), else the CPU.
    #[default]
    Auto,
    /// The CPU.
    Cpu,
    /// CUDA GPU with this ordinal.
    Cuda(usize),
}

/// A device that was asked for and cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The text is none of `auto`, `cpu`, `cuda`, `cuda:N`.
    #[error("unknown device `{0}`: expected auto, cpu, cuda or cuda:N (N = GPU index)")]
    Unknown(String),
    /// CUDA was asked for in a build without the `cuda` feature.
    #[error(
        "device cuda:{0}: this chi was built without CUDA; rebuild with \
         `cargo build --release -p chi-cli --features cuda` or use --device cpu"
    )]
    NotBuilt(usize),
    /// The CUDA device could not be opened (no such GPU, driver error).
    #[error("device cuda:{ordinal}: {source}")]
    Open {
        /// GPU index.
        ordinal: usize,
        /// Candle's error.
        source: candle_core::Error,
    },
}

impl FromStr for DeviceChoice {
    type Err = DeviceError;

    fn from_str(s: &str) -> Result<Self, DeviceError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" | "gpu" => Ok(Self::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| DeviceError::Unknown(s.to_string())),
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl DeviceChoice {
    /// Opens the device.
    pub fn open(self) -> Result<Device, DeviceError> {
        match self {
            Self::Cpu => Ok(Device::Cpu),
            Self::Auto if !candle_core::utils::cuda_is_available() => Ok(Device::Cpu),
            Self::Auto => Ok(Device::new_cuda(0).unwrap_or(Device::Cpu)),
            Self::Cuda(n) if !candle_core::utils::cuda_is_available() => {
                Err(DeviceError::NotBuilt(n))
            }
            Self::Cuda(ordinal) => {
                Device::new_cuda(ordinal).map_err(|source| DeviceError::Open { ordinal, source })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_print_back() {
        for (text, choice) in [
            ("auto", DeviceChoice::Auto),
            ("CPU", DeviceChoice::Cpu),
            ("cuda", DeviceChoice::Cuda(0)),
            ("cuda:3", DeviceChoice::Cuda(3)),
        ] {
            let parsed: DeviceChoice = text.parse().unwrap();
            assert_eq!(parsed, choice, "{text}");
            assert_eq!(parsed.to_string().parse::<DeviceChoice>().unwrap(), choice);
        }
        for bad in ["tpu", "cuda:", "cuda:x", "cuda:-1", ""] {
            let err = bad.parse::<DeviceChoice>().unwrap_err().to_string();
            assert!(
                err.contains("unknown device") && err.contains("cuda:N"),
                "{err}"
            );
        }
    }

    #[test]
    fn cpu_opens_and_cuda_without_the_feature_is_an_error_that_says_how_to_get_it() {
        assert!(DeviceChoice::Cpu.open().unwrap().is_cpu());
        if candle_core::utils::cuda_is_available() {
            return; // a CUDA build: the error path does not apply
        }
        assert!(DeviceChoice::Auto.open().unwrap().is_cpu());
        let err = DeviceChoice::Cuda(1).open().unwrap_err().to_string();
        assert!(
            err.contains("cuda:1") && err.contains("--features cuda"),
            "{err}"
        );
    }
}
