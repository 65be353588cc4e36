//! The one place where the compute device is chosen. Everything else takes a `Device`.
//!
//! Flex is always there. `wgpu` (the `gpu` cargo feature: burn's wgpu backend, WGSL shaders on
//! Vulkan, Metal or DX12) and `vulkan` (the `vulkan` feature: the same backend compiling to
//! SPIR-V, pinned to the Vulkan API) open a GPU adapter: a discrete GPU first, or the one
//! [`Adapter`] names. Opening is fallible and says what it tried; a device is opened once per
//! process and reused (burn initialises a wgpu runtime only once).

use std::fmt;
use std::str::FromStr;

use anyhow::{Result, bail};
use burn::tensor::Device;

/// The host's physical memory in bytes (`None` where the system does not say). Sizes whose
/// tensors cannot fit it are refused before any work (`NetConfig::check_memory`).
pub fn host_memory() -> Option<u64> {
    // SAFETY: sysconf only reads system configuration values.
    let (pages, page) = unsafe { (libc::sysconf(libc::_SC_PHYS_PAGES), libc::sysconf(libc::_SC_PAGESIZE)) };
    (pages > 0 && page > 0).then(|| pages as u64 * page as u64)
}

/// Makes glibc's `malloc` keep freed memory for the next allocation instead of returning it to
/// the system: blocks up to 32 MB (glibc's largest mmap threshold, fixed rather than adapting)
/// come from the heap, the heap is never trimmed and grows 256 MB at a time. The networks
/// allocate and free the same large buffers every pass; with glibc's defaults each one was a
/// fresh `mmap`, page faults on first touch and a `munmap` with TLB shootdowns on the other
/// core (a quarter of the 640x192 forward's profile; the forward went from 1.2–1.3 s to
/// 0.82–0.84 s, peak memory unchanged).
///
/// With `one_arena` (inference: `predict`, `eval`, the Python module) every thread allocates
/// from the one main heap: the work runs on rayon's workers ([`on_a_worker`]), and a worker's
/// own arena grows in 64 MB heaps that are unmapped once free, so the forward's large maps
/// were fresh pages every pass, 34,000 page faults per 640x192 forward; in the main heap they
/// are reused (the forward 481–527 -> 454–471 ms, peak memory 530 -> 483 MB). A
/// training step's many small allocations from both workers contend for its lock instead
/// (the demo step 3–8% slower with it), so training keeps glibc's per-thread arenas. Call
/// it once at start, before the worker threads allocate; elsewhere than glibc it does
/// nothing.
pub fn keep_freed_memory(one_arena: bool) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; it takes the allocator's own locks.
    unsafe {
        if one_arena {
            libc::mallopt(libc::M_ARENA_MAX, 1);
        }
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = one_arena;
}

/// Starts rayon's global pool (the Flex kernels' and burn-flex's threads: `RAYON_NUM_THREADS`,
/// else one per core) with 16 MB stacks, as deep as the main thread's, so that a command can
/// run on one of its workers ([`on_a_worker`]). Does nothing when the pool already runs.
pub fn start_threads() {
    let _ = rayon::ThreadPoolBuilder::new().stack_size(16 << 20).build_global();
}

/// Runs `work` on a worker of rayon's global pool when the pool has two threads or more (else
/// here). From a thread outside the pool every parallel operation is a hand-off: the job is
/// queued, the caller sleeps until a worker has run it, and the caller's own core is a third
/// thread competing for two; on a worker the caller takes part in its own jobs. The demo's
/// training step went from 1.10 s to 0.785 s (batch 6 at 64x224, 2 cores), the 640x192
/// forward is unchanged. With one thread the caller stays where it is: a worker waiting on a
/// channel would starve a job queued by another thread.
pub fn on_a_worker<R: Send>(work: impl FnOnce() -> R + Send) -> R {
    if rayon::current_num_threads() >= 2 { rayon::scope(|_| work()) } else { work() }
}

/// The environment variable that selects the adapter where no `--adapter` is given.
pub const ADAPTER_ENV: &str = "SWINDEPTH_ADAPTER";

/// Compute backends.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceKind {
    /// burn-flex: pure-Rust CPU backend (multi-threaded, SIMD), with swindepth's own kernels.
    #[default]
    Flex,
    /// burn's wgpu backend: the graphics API and shader language are the runtime's choice
    /// (WGSL; SPIR-V on Vulkan adapters in a build with the `vulkan` feature).
    Wgpu,
    /// burn's wgpu backend pinned to Vulkan, compiling to SPIR-V (`vulkan` feature).
    Vulkan,
}

impl DeviceKind {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Flex => "flex",
            DeviceKind::Wgpu => "wgpu",
            DeviceKind::Vulkan => "vulkan",
        }
    }

    /// Whether this binary was built with the backend.
    pub fn compiled(self) -> bool {
        match self {
            DeviceKind::Flex => true,
            DeviceKind::Wgpu => cfg!(feature = "gpu"),
            DeviceKind::Vulkan => cfg!(feature = "vulkan"),
        }
    }

    /// The inference device on `adapter` (ignored by Flex), opened now: an error names the
    /// backend and adapter tried when the binary lacks the feature or no adapter comes up.
    pub fn open(self, adapter: Adapter) -> Result<Device> {
        if !self.compiled() {
            let feature = if self == DeviceKind::Vulkan { "vulkan" } else { "gpu" };
            bail!(
                "this swindepth was built without the `{feature}` feature, so `--device {}` is not available; \
                 rebuild with `cargo build --release --features {feature}` (see docs/gpu.md)",
                self.name()
            );
        }
        match self {
            DeviceKind::Flex => Ok(Device::flex()),
            DeviceKind::Wgpu | DeviceKind::Vulkan => gpu::open(self, adapter),
        }
    }

    /// The backend called `name` (`flex`, `wgpu`, `vulkan`).
    pub fn from_name(name: &str) -> Result<Self> {
        [DeviceKind::Flex, DeviceKind::Wgpu, DeviceKind::Vulkan]
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| anyhow::anyhow!("unknown device {name:?}; one of flex, wgpu, vulkan"))
    }

    /// The inference device on the adapter a user named (`--adapter`, Python's `adapter=`), if
    /// any: none for Flex (naming one is an error), else `adapter`, `$SWINDEPTH_ADAPTER` or
    /// the default.
    pub fn open_named(self, adapter: Option<Adapter>) -> Result<Device> {
        let adapter = match (self, adapter) {
            (DeviceKind::Flex, Some(a)) => bail!("--adapter {a} applies to --device wgpu or vulkan, not flex"),
            (_, Some(a)) => a,
            (DeviceKind::Flex, None) => Adapter::Default,
            (_, None) => Adapter::from_env()?,
        };
        self.open(adapter)
    }

    /// The training device (with autodiff) on `adapter`.
    pub fn open_autodiff(self, adapter: Adapter) -> Result<Device> {
        Ok(self.open(adapter)?.autodiff())
    }
}

impl fmt::Display for DeviceKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which GPU adapter a wgpu device opens (wgpu's adapter kinds; indices count adapters of that
/// kind, from 0). Written `default`, `discrete[:N]`, `integrated[:N]`, `virtual[:N]` or `cpu`
/// (a software Vulkan device such as Mesa's lavapipe).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Adapter {
    /// wgpu's high-performance preference: a discrete GPU where there is one.
    #[default]
    Default,
    Discrete(usize),
    Integrated(usize),
    Virtual(usize),
    Cpu,
}

impl Adapter {
    /// `SWINDEPTH_ADAPTER` when set, the default otherwise.
    pub fn from_env() -> Result<Self> {
        match std::env::var(ADAPTER_ENV) {
            Ok(v) => v.parse().map_err(|e| anyhow::anyhow!("{ADAPTER_ENV}: {e}")),
            Err(std::env::VarError::NotPresent) => Ok(Adapter::Default),
            Err(e) => bail!("{ADAPTER_ENV}: {e}"),
        }
    }
}

impl FromStr for Adapter {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let (name, index) = match s.split_once(':') {
            Some((n, i)) => {
                let i = i.parse::<usize>().map_err(|_| format!("adapter index `{i}` in `{s}` is not a number"))?;
                (n, Some(i))
            }
            None => (s, None),
        };
        let i = index.unwrap_or(0);
        match (name.to_ascii_lowercase().as_str(), index) {
            ("default", None) => Ok(Adapter::Default),
            ("cpu", None) => Ok(Adapter::Cpu),
            ("discrete", _) => Ok(Adapter::Discrete(i)),
            ("integrated", _) => Ok(Adapter::Integrated(i)),
            ("virtual", _) => Ok(Adapter::Virtual(i)),
            _ => Err(format!(
                "unknown adapter `{s}`: expected default, discrete[:N], integrated[:N], virtual[:N] or cpu"
            )),
        }
    }
}

impl fmt::Display for Adapter {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Adapter::Default => f.write_str("default"),
            Adapter::Discrete(i) => write!(f, "discrete:{i}"),
            Adapter::Integrated(i) => write!(f, "integrated:{i}"),
            Adapter::Virtual(i) => write!(f, "virtual:{i}"),
            Adapter::Cpu => f.write_str("cpu"),
        }
    }
}

/// What runs `device`, for logs: `flex (CPU)` or the adapter's name.
pub fn describe(device: &Device) -> String {
    #[cfg(feature = "gpu")]
    if let Some(id) = device.clone().without_autodiff().identity() {
        return format!("wgpu: {}", id.name);
    }
    let _ = device;
    "flex (CPU)".to_string()
}

/// Bytes the device's allocator holds (pages kept for reuse included): after a training step,
/// its peak memory. `None` on Flex, which does not report it.
pub fn memory_reserved(device: &Device) -> Option<u64> {
    device.clone().without_autodiff().memory_pool_usage().map(|u| u.bytes_reserved)
}

/// The process's peak resident memory in bytes (Linux's `VmHWM`): on the CPU, what a
/// forward or a step needed at most, the program itself included. `None` where `/proc` has none.
pub fn peak_resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// Seeds `device`'s random generator and Flex's. What training draws at random on a device
/// (stochastic depth's masks) is drawn by Flex and uploaded, so that a seeded run draws the
/// same numbers on every device; the device's own generator is seeded too for anything else.
pub fn seed(device: &Device, seed: u64) {
    device.seed(seed);
    Device::flex().seed(seed);
}

/// Waits for the device's queued work (timings on a GPU, whose calls return before the work
/// is done). An execution failure is an error.
pub fn sync(device: &Device) -> Result<()> {
    device.sync().map_err(|e| anyhow::anyhow!("device execution failed: {e:?}"))
}

#[cfg(feature = "gpu")]
mod gpu {
    use std::sync::Mutex;

    use anyhow::{Result, anyhow};
    use burn::tensor::Device;

    use super::{Adapter, DeviceKind};

    /// Devices opened so far: burn's wgpu runtime initialises each selector once.
    static OPENED: Mutex<Vec<((DeviceKind, Adapter), Device)>> = Mutex::new(Vec::new());

    pub(super) fn open(kind: DeviceKind, adapter: Adapter) -> Result<Device> {
        let mut opened = OPENED.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, d)) = opened.iter().find(|(k, _)| *k == (kind, adapter)) {
            return Ok(d.clone());
        }
        let selector = match adapter {
            Adapter::Default => burn::tensor::DeviceKind::DefaultDevice,
            Adapter::Discrete(i) => burn::tensor::DeviceKind::DiscreteGpu(i),
            Adapter::Integrated(i) => burn::tensor::DeviceKind::IntegratedGpu(i),
            Adapter::Virtual(i) => burn::tensor::DeviceKind::VirtualGpu(i),
            Adapter::Cpu => burn::tensor::DeviceKind::Cpu,
        };
        let api = match kind {
            #[cfg(feature = "vulkan")]
            DeviceKind::Vulkan => burn::tensor::wgpu::WgpuBackend::Vulkan,
            _ => burn::tensor::wgpu::WgpuBackend::Auto,
        };
        let device = Device::wgpu_options().device_kind(selector).graphics_api(api).init().map_err(|e| {
            anyhow!(
                "no {} device on adapter `{adapter}`: {e}. A GPU needs a Vulkan driver (NVIDIA's, Mesa's \
                 radv/anv, or lavapipe from `mesa-vulkan-drivers` on the CPU) and the loader `libvulkan1`; \
                 choose another adapter with --adapter or {}",
                kind.name(),
                super::ADAPTER_ENV
            )
        })?;
        opened.push(((kind, adapter), device.clone()));
        Ok(device)
    }
}

#[cfg(not(feature = "gpu"))]
mod gpu {
    use anyhow::{Result, bail};
    use burn::tensor::Device;

    use super::{Adapter, DeviceKind};

    pub(super) fn open(kind: DeviceKind, _: Adapter) -> Result<Device> {
        bail!("`{kind}` is not compiled into this binary")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adapters_parse_and_print_back() {
        for s in ["default", "cpu", "discrete:0", "discrete:2", "integrated:1", "virtual:0"] {
            assert_eq!(s.parse::<Adapter>().unwrap().to_string(), s);
        }
        assert_eq!("discrete".parse::<Adapter>(), Ok(Adapter::Discrete(0)));
        assert!("gpu".parse::<Adapter>().unwrap_err().contains("unknown adapter `gpu`"));
        assert!("discrete:x".parse::<Adapter>().unwrap_err().contains("not a number"));
        assert!("cpu:1".parse::<Adapter>().is_err());
    }

    #[test]
    fn a_backend_missing_from_the_build_is_an_error_naming_the_feature() {
        for kind in [DeviceKind::Wgpu, DeviceKind::Vulkan] {
            if !kind.compiled() {
                let e = kind.open(Adapter::Default).unwrap_err().to_string();
                assert!(e.contains("built without") && e.contains(kind.name()), "{e}");
            }
        }
        assert!(DeviceKind::Flex.open(Adapter::Cpu).is_ok());
    }
}
