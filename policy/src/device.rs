//! The one device choice of every command that trains or decides: `--device cpu|cuda[:N]|
//! wgpu[:N|:cpu]|ndarray` (or `FORESIGHT_DEVICE`). `cpu` is burn's pure-Rust flex backend, the
//! default build; `cuda` and `wgpu` are burn's cubecl backends and `ndarray` its older CPU one,
//! compiled in by the cargo features of the same names (`cargo build --release --features
//! wgpu`). The code paths are the same on each: burn's dispatch `Device` picks the backend at
//! run time, and every model, trainer and policy is built on [`current`].

use burn::prelude::Device;
use std::sync::OnceLock;

/// Where the policy trains and decides.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceChoice {
    /// burn's flex backend on the CPU (the default).
    Cpu,
    /// burn's ndarray backend on the CPU (`ndarray` feature; deprecated by burn 0.22 for flex,
    /// and measured slower here: docs/benchmarks.md).
    NdArray,
    /// CUDA GPU N (`cuda` feature).
    Cuda(usize),
    /// A wgpu adapter (`wgpu` feature): the default one (a high-power GPU first), discrete GPU
    /// N, or the software rasterizer (`wgpu:cpu`, e.g. Mesa's lavapipe).
    Wgpu(WgpuAdapter),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WgpuAdapter {
    Default,
    Discrete(usize),
    Software,
}

impl std::str::FromStr for DeviceChoice {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "device `{s}`: use `cpu`, `cuda`, `cuda:N`, `wgpu`, `wgpu:N` (discrete GPU N), \
                 `wgpu:cpu` (a software Vulkan driver) or `ndarray`"
            )
        };
        let index = |n: &str| n.parse::<usize>().map_err(|_| bad());
        match s.trim().split_once(':') {
            None => match s.trim() {
                "cpu" => Ok(Self::Cpu),
                "ndarray" => Ok(Self::NdArray),
                "cuda" => Ok(Self::Cuda(0)),
                "wgpu" => Ok(Self::Wgpu(WgpuAdapter::Default)),
                _ => Err(bad()),
            },
            Some(("cuda", n)) => Ok(Self::Cuda(index(n)?)),
            Some(("wgpu", "cpu")) => Ok(Self::Wgpu(WgpuAdapter::Software)),
            Some(("wgpu", n)) => Ok(Self::Wgpu(WgpuAdapter::Discrete(index(n)?))),
            Some(_) => Err(bad()),
        }
    }
}

impl std::fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::NdArray => f.write_str("ndarray"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
            Self::Wgpu(WgpuAdapter::Default) => f.write_str("wgpu"),
            Self::Wgpu(WgpuAdapter::Discrete(n)) => write!(f, "wgpu:{n}"),
            Self::Wgpu(WgpuAdapter::Software) => f.write_str("wgpu:cpu"),
        }
    }
}

impl serde::Serialize for DeviceChoice {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> serde::Deserialize<'de> for DeviceChoice {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

fn not_built(choice: DeviceChoice, feature: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "device `{choice}` needs burn's {feature} backend, which this build does not have; \
         build with `cargo build --release --features {feature}`, or use `--device cpu`"
    )
}

impl DeviceChoice {
    /// The burn device, or why this build cannot give it.
    pub fn device(self) -> anyhow::Result<Device> {
        match self {
            Self::Cpu => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::NdArray => Ok(Device::ndarray()),
            #[cfg(not(feature = "ndarray"))]
            Self::NdArray => Err(not_built(self, "ndarray")),
            #[cfg(feature = "cuda")]
            Self::Cuda(n) => Ok(Device::cuda(n)),
            #[cfg(not(feature = "cuda"))]
            Self::Cuda(_) => Err(not_built(self, "cuda")),
            #[cfg(feature = "wgpu")]
            Self::Wgpu(adapter) => {
                use burn::tensor::DeviceKind;
                Ok(Device::wgpu(match adapter {
                    WgpuAdapter::Default => DeviceKind::DefaultDevice,
                    WgpuAdapter::Discrete(n) => DeviceKind::DiscreteGpu(n),
                    WgpuAdapter::Software => DeviceKind::Cpu,
                }))
            }
            #[cfg(not(feature = "wgpu"))]
            Self::Wgpu(_) => Err(not_built(self, "wgpu")),
        }
    }
}

static CHOSEN: OnceLock<(DeviceChoice, Device)> = OnceLock::new();

/// Makes `choice` this process's device; called once, at start, before any model is built
/// (a second call with another choice is refused: models already built would stay where
/// they are).
pub fn select(choice: DeviceChoice) -> anyhow::Result<()> {
    let device = choice.device()?;
    let (held, _) = CHOSEN.get_or_init(|| (choice, device));
    anyhow::ensure!(
        *held == choice,
        "device already chosen as `{held}`; cannot switch to `{choice}` in one process"
    );
    Ok(())
}

/// A service's configured device (its `device` key), unless `--device` or `FORESIGHT_DEVICE`
/// chose one already: those win, as flags and variables do over a config file.
pub fn select_unless_chosen(choice: Option<DeviceChoice>) -> anyhow::Result<()> {
    match choice {
        Some(choice) if CHOSEN.get().is_none() => select(choice),
        _ => Ok(()),
    }
}

/// This process's device: the one [`select`]ed, else the CPU.
pub fn current() -> Device {
    CHOSEN
        .get()
        .map_or_else(Device::flex, |(_, device)| device.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn choices_parse_and_print_back() {
        for text in [
            "cpu", "ndarray", "cuda:0", "cuda:3", "wgpu", "wgpu:1", "wgpu:cpu",
        ] {
            let c: DeviceChoice = text.parse().unwrap();
            assert_eq!(c.to_string(), text);
        }
        assert_eq!(
            "cuda".parse::<DeviceChoice>().unwrap(),
            DeviceChoice::Cuda(0)
        );
        for bad in ["gpu", "cuda:x", "wgpu:", "tpu:0", ""] {
            let e = bad.parse::<DeviceChoice>().unwrap_err();
            assert!(e.contains("use `cpu`"), "{bad}: {e}");
        }
    }

    #[cfg(not(feature = "wgpu"))]
    #[test]
    fn a_backend_not_built_names_its_feature() {
        let e = DeviceChoice::Wgpu(WgpuAdapter::Default)
            .device()
            .unwrap_err()
            .to_string();
        assert!(e.contains("--features wgpu"), "{e}");
    }
}
