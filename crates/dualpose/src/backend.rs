//! Run-time choice among the Burn backends compiled into this binary: `--backend` takes exactly
//! the compiled ones, so a backend that was not compiled in is refused when the arguments are
//! parsed, with the list of those that were.

use burn::tensor::Device;
use clap::builder::PossibleValue;

/// A Burn backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// Burn's flex CPU backend (the default: faster than ndarray here).
    Flex,
    /// Burn's ndarray CPU backend.
    Ndarray,
    /// wgpu: Vulkan, Metal or DX12 GPUs (and Mesa lavapipe with `CUBECL_WGPU_DEFAULT_DEVICE=Cpu`).
    Wgpu,
}

/// The backends of this build, default first.
const COMPILED: &[Backend] = &[
    #[cfg(feature = "flex")]
    Backend::Flex,
    #[cfg(feature = "ndarray")]
    Backend::Ndarray,
    #[cfg(feature = "wgpu")]
    Backend::Wgpu,
];

impl Backend {
    /// The name `--backend` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Flex => "flex",
            Self::Ndarray => "ndarray",
            Self::Wgpu => "wgpu",
        }
    }

    /// The backends compiled into this binary.
    pub fn compiled() -> &'static [Backend] {
        COMPILED
    }

    /// The device; a backend not compiled into this binary is an error (the command line only
    /// parses compiled ones). For wgpu the adapter is the first one wgpu offers (a real GPU where
    /// present); set `CUBECL_WGPU_DEFAULT_DEVICE=Cpu` to force a software adapter such as Mesa
    /// lavapipe.
    pub fn device(self) -> anyhow::Result<Device> {
        match self {
            #[cfg(feature = "flex")]
            Self::Flex => Ok(Device::flex()),
            // Deprecated since burn 0.22.0 in favour of flex, still supported.
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Self::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[allow(unreachable_patterns)]
            _ => anyhow::bail!(
                "backend {} is not compiled into this binary (build with --features {})",
                self.name(),
                self.name()
            ),
        }
    }
}

impl Backend {
    /// The devices of `indices`, in order (empty: the one default device of [`Backend::device`]).
    /// The CPU backends have one device, index 0; for wgpu, index `i` is the `i`-th adapter wgpu
    /// enumerates, and index 0 is the default adapter when it enumerates none (a software
    /// adapter such as lavapipe is not enumerated). An index may repeat.
    pub fn devices(self, indices: &[usize]) -> anyhow::Result<Vec<Device>> {
        if indices.is_empty() {
            return Ok(vec![self.device()?]);
        }
        let listed = self.enumerated();
        indices
            .iter()
            .map(|&i| match listed.get(i) {
                Some(device) => Ok(device.clone()),
                None if i == 0 => self.device(),
                None => anyhow::bail!(
                    "--devices {i}: backend {self} has {} device(s) here (indices from 0; repeat an index for several replicas on one device)",
                    listed.len().max(1)
                ),
            })
            .collect()
    }

    /// The devices the backend lists beyond its default one (none for the CPU backends).
    fn enumerated(self) -> Vec<Device> {
        match self {
            #[cfg(feature = "wgpu")]
            Self::Wgpu => Device::enumerate(burn::tensor::DeviceType::Wgpu).into_vec(),
            _ => Vec::new(),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl clap::ValueEnum for Backend {
    fn value_variants<'a>() -> &'a [Self] {
        COMPILED
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.name()))
    }
}

/// The default backend's name: flex when compiled in, else the first compiled one.
pub const DEFAULT: &str = if cfg!(feature = "flex") {
    "flex"
} else if cfg!(feature = "ndarray") {
    "ndarray"
} else {
    "wgpu"
};

/// The `--backend` option shared by every command that runs the network.
#[derive(Debug, Clone, clap::Args)]
pub struct BackendArg {
    /// Backend (those compiled into this binary).
    #[arg(long, default_value = DEFAULT)]
    pub backend: Backend,
}

impl BackendArg {
    /// The chosen device.
    pub fn device(&self) -> anyhow::Result<Device> {
        self.backend.device()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Probe {
        #[command(flatten)]
        backend: BackendArg,
    }

    #[test]
    fn only_compiled_backends_parse() {
        let parsed = Probe::try_parse_from(["probe"]).unwrap();
        assert_eq!(parsed.backend.backend.name(), DEFAULT);
        for b in Backend::compiled() {
            let parsed = Probe::try_parse_from(["probe", "--backend", b.name()]).unwrap();
            assert_eq!(parsed.backend.backend, *b);
        }
        let err = Probe::try_parse_from(["probe", "--backend", "cuda"])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cuda") && err.contains("possible values"),
            "{err}"
        );
    }
}
