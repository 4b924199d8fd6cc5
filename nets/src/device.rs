//! Which libtorch device a process computes on: `--device cpu|cuda|auto` of every tch
//! part (learner, imaginers, pretraining, evaluation suite, benches).
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use tch::Device;

/// The device asked for. `auto` (the default) is the first CUDA GPU when libtorch sees
/// one, else the CPU, so the same configuration runs on a laptop and on a GPU machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    /// The CPU.
    Cpu,
    /// The first CUDA GPU; an error where libtorch sees none.
    Cuda,
    /// CUDA when available, else the CPU.
    #[default]
    Auto,
}

/// `--device cuda` on a machine where libtorch sees no GPU.
#[derive(Debug, thiserror::Error)]
#[error(
    "--device cuda: libtorch sees no CUDA GPU here (tch::Cuda::is_available() is false; check `nvidia-smi` \
     and that the torch wheel has its CUDA libraries); use --device cpu or auto"
)]
pub struct NoCuda;

impl DeviceChoice {
    /// The tch device this choice means on this machine.
    pub fn resolve(self) -> Result<Device, NoCuda> {
        match self {
            DeviceChoice::Cpu => Ok(Device::Cpu),
            DeviceChoice::Cuda if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
            DeviceChoice::Cuda => Err(NoCuda),
            DeviceChoice::Auto => Ok(Device::cuda_if_available()),
        }
    }
}

/// A device in words, for logs and metrics: `cpu` or `cuda:0`.
pub fn describe(device: Device) -> String {
    match device {
        Device::Cuda(i) => format!("cuda:{i}"),
        Device::Mps => "mps".into(),
        Device::Vulkan => "vulkan".into(),
        Device::Cpu => "cpu".into(),
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Cuda => "cuda",
            DeviceChoice::Auto => "auto",
        })
    }
}

impl FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(DeviceChoice::Cpu),
            "cuda" | "gpu" => Ok(DeviceChoice::Cuda),
            "auto" => Ok(DeviceChoice::Auto),
            other => Err(format!("device {other:?}: expected cpu, cuda or auto")),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn choices_parse_print_and_resolve() {
        for c in [DeviceChoice::Cpu, DeviceChoice::Cuda, DeviceChoice::Auto] {
            assert_eq!(c.to_string().parse::<DeviceChoice>().unwrap(), c);
        }
        assert!("tpu".parse::<DeviceChoice>().unwrap_err().contains("cpu, cuda or auto"));
        assert_eq!(DeviceChoice::Cpu.resolve().unwrap(), Device::Cpu);
        let auto = DeviceChoice::Auto.resolve().unwrap();
        assert_eq!(auto == Device::Cpu, !tch::Cuda::is_available());
        assert_eq!(DeviceChoice::Cuda.resolve().is_ok(), tch::Cuda::is_available());
    }
}
