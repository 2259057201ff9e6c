//! `--device` of the commands that run the model (train, eval, infer, focus, demo).

use crate::device::DeviceChoice;
use clap::Args;

/// Where the model runs.
#[derive(Args, Clone, Copy, Debug, Default)]
pub struct DeviceArgs {
    /// Where the model runs: auto (GPU 0 in a CUDA build with a GPU, else the CPU), cpu,
    /// cuda or cuda:N. CUDA needs `cargo build --release -p chi-cli --features cuda`.
    #[arg(long, default_value = "auto")]
    pub device: DeviceChoice,
}

impl DeviceArgs {
    /// Opens the device, failing with a message that names it.
    pub fn open(&self) -> anyhow::Result<candle_core::Device> {
        Ok(self.device.open()?)
    }
}
