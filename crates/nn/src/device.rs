//! Where the networks run: `--device cpu` (the default) or `--device cuda[:N]` in a build with
//! the `cuda` feature (candle's CUDA backend; needs the CUDA toolkit at build time).
//!
//! The CPU gets gazeline's own kernels (`conv`, `softmax`); every other device gets candle's
//! generic ops for the same maths. [`with_generic_ops`] forces the generic path on the CPU,
//! so the tests check what a GPU runs against the CPU kernels without a GPU.

use std::cell::Cell;
use std::fmt;
use std::str::FromStr;

use candle_core::Device;

use gazeline_base::error::{Error, Result};

/// A device named on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceSpec {
    #[default]
    Cpu,
    /// A CUDA device by ordinal.
    Cuda(usize),
}

impl FromStr for DeviceSpec {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<DeviceSpec, String> {
        let bad = || format!("unknown device {s:?}: expected cpu, cuda or cuda:N (N = 0, 1, ...)");
        match s {
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" => Ok(DeviceSpec::Cuda(0)),
            _ => {
                let n = s.strip_prefix("cuda:").ok_or_else(bad)?;
                n.parse().map(DeviceSpec::Cuda).map_err(|_| bad())
            }
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl DeviceSpec {
    /// Opens the device, or says what is missing: the `cuda` feature, or the GPU itself.
    pub fn open(self) -> Result<Device> {
        match self {
            DeviceSpec::Cpu => Ok(Device::Cpu),
            DeviceSpec::Cuda(_) if !candle_core::utils::cuda_is_available() => {
                Err(Error::Usage(format!(
                    "--device {self}: this gazeline was built without CUDA; rebuild with \
                     `cargo build --release --features cuda` (needs the CUDA toolkit, nvcc) \
                     or use --device cpu"
                )))
            }
            DeviceSpec::Cuda(n) => Device::new_cuda(n).map_err(|e| {
                Error::Usage(format!(
                    "--device {self}: no usable CUDA device {n} ({e}); check nvidia-smi, \
                     or use --device cpu"
                ))
            }),
        }
    }
}

thread_local! {
    static GENERIC_OPS: Cell<bool> = const { Cell::new(false) };
}

/// Whether gazeline's CPU kernels serve an op on `device` (else candle's generic ops do).
pub fn cpu_kernels(device: &Device) -> bool {
    matches!(device, Device::Cpu) && !GENERIC_OPS.with(Cell::get)
}

/// Runs `f` with candle's generic ops on the CPU too: the path a GPU takes, checkable here.
/// Per thread; restored when `f` returns or panics.
pub fn with_generic_ops<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            GENERIC_OPS.with(|g| g.set(self.0));
        }
    }
    let _restore = Restore(GENERIC_OPS.with(|g| g.replace(true)));
    f()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_print() {
        for (text, spec) in [
            ("cpu", DeviceSpec::Cpu),
            ("cuda", DeviceSpec::Cuda(0)),
            ("cuda:3", DeviceSpec::Cuda(3)),
        ] {
            assert_eq!(text.parse::<DeviceSpec>().unwrap(), spec);
        }
        assert_eq!(DeviceSpec::Cuda(1).to_string(), "cuda:1");
        for bad in ["gpu", "cuda:", "cuda:x", "CPU", "cuda:-1"] {
            let e = bad.parse::<DeviceSpec>().unwrap_err();
            assert!(e.contains("expected cpu, cuda or cuda:N"), "{bad}: {e}");
        }
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn cuda_without_the_feature_says_how_to_get_it() {
        let e = DeviceSpec::Cuda(0).open().unwrap_err().to_string();
        assert!(e.contains("--features cuda"), "{e}");
        assert!(DeviceSpec::Cpu.open().unwrap().is_cpu());
    }

    #[test]
    fn the_generic_switch_is_scoped() {
        let cpu = Device::Cpu;
        assert!(cpu_kernels(&cpu));
        let inside = with_generic_ops(|| cpu_kernels(&cpu));
        assert!(!inside);
        assert!(cpu_kernels(&cpu));
        let r = std::panic::catch_unwind(|| with_generic_ops(|| panic!("inside")));
        assert!(r.is_err());
        assert!(cpu_kernels(&cpu), "a panic must restore the switch");
    }
}
