//! Run-time choice among the Burn backends compiled into this build, by name (`flex`,
//! `ndarray`, `wgpu`): the one place a [`Device`] is constructed from a user's choice. A backend
//! that was not compiled in is an error naming the cargo feature that adds it.

use crate::error::{Result, TrainError, fail};
/// The device a backend gives (Burn's).
pub use burn::tensor::Device;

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
pub const COMPILED: &[Backend] = &[
    #[cfg(feature = "flex")]
    Backend::Flex,
    #[cfg(feature = "ndarray")]
    Backend::Ndarray,
    #[cfg(feature = "wgpu")]
    Backend::Wgpu,
];

impl Backend {
    /// The backend's name (what `--backend` takes).
    pub fn name(self) -> &'static str {
        match self {
            Self::Flex => "flex",
            Self::Ndarray => "ndarray",
            Self::Wgpu => "wgpu",
        }
    }

    /// The backends compiled into this build.
    pub fn compiled() -> &'static [Backend] {
        COMPILED
    }

    /// The device; a backend not compiled into this binary is an error (the command line only
    /// parses compiled ones). For wgpu the adapter is the first one wgpu offers (a real GPU where
    /// present); set `CUBECL_WGPU_DEFAULT_DEVICE=Cpu` to force a software adapter such as Mesa
    /// lavapipe.
    pub fn device(self) -> Result<Device> {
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
            _ => fail!(
                "backend {} is not compiled into this build (build with --features {})",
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
    pub fn devices(self, indices: &[usize]) -> Result<Vec<Device>> {
        if indices.is_empty() {
            return Ok(vec![self.device()?]);
        }
        let listed = self.enumerated();
        indices
            .iter()
            .map(|&i| match listed.get(i) {
                Some(device) => Ok(device.clone()),
                None if i == 0 => self.device(),
                None => Err(TrainError::invalid(format!(
                    "--devices {i}: backend {self} has {} device(s) here (indices from 0; repeat an index for several replicas on one device)",
                    listed.len().max(1)
                ))),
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

impl std::str::FromStr for Backend {
    type Err = TrainError;

    /// A compiled backend by name; another is an error listing the compiled ones.
    fn from_str(name: &str) -> Result<Self> {
        let names: Vec<&str> = COMPILED.iter().map(|b| b.name()).collect();
        COMPILED
            .iter()
            .copied()
            .find(|b| b.name() == name)
            .ok_or_else(|| {
                TrainError::invalid(format!(
                    "backend `{name}` is not compiled into this build (compiled: {})",
                    names.join(", ")
                ))
            })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compiled_backends_parse_by_name_and_others_are_refused() {
        for b in COMPILED {
            assert_eq!(b.name().parse::<Backend>().unwrap(), *b);
        }
        assert_eq!(DEFAULT.parse::<Backend>().unwrap().name(), DEFAULT);
        let err = "cuda".parse::<Backend>().unwrap_err().to_string();
        assert!(err.contains("cuda") && err.contains("compiled: "), "{err}");
    }
}
