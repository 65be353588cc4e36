//! The one place where the compute device is chosen. Everything else takes a `Device`.

use burn::tensor::Device;

/// Compute backends this build can run on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// burn-flex: pure-Rust CPU backend (multi-threaded, SIMD), with swindepth's own kernels.
    #[default]
    Flex,
}

impl DeviceKind {
    /// The inference device.
    pub fn device(self) -> Device {
        match self {
            DeviceKind::Flex => Device::flex(),
        }
    }

    /// The training device (with autodiff).
    pub fn autodiff(self) -> Device {
        self.device().autodiff()
    }
}
