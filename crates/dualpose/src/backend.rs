//! Run-time choice among the Burn backends compiled into this binary.

use anyhow::{Result, bail};
use burn::tensor::Device;

/// Backends compiled into this binary, spelled as `--backend` accepts them.
pub fn compiled_backends() -> Vec<&'static str> {
    [
        cfg!(feature = "flex").then_some("flex"),
        cfg!(feature = "ndarray").then_some("ndarray"),
        cfg!(feature = "wgpu").then_some("wgpu"),
    ]
    .into_iter()
    .flatten()
    .collect()
}

/// The device for `--backend NAME`; the error lists what was compiled in. For `wgpu`, the adapter
/// is the first one wgpu offers (a real GPU where present); set `CUBECL_WGPU_DEFAULT_DEVICE=Cpu`
/// to force a software adapter such as Mesa lavapipe.
pub fn device_for(name: &str) -> Result<Device> {
    match name {
        #[cfg(feature = "flex")]
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        "ndarray" => {
            #[allow(deprecated)] // deprecated since burn 0.22.0 in favour of flex, still supported
            let device = Device::ndarray();
            Ok(device)
        }
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        other => bail!(
            "backend `{other}` is not compiled into this binary (available: {})",
            compiled_backends().join(", ")
        ),
    }
}
