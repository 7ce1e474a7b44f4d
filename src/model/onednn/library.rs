//! The oneDNN library itself: installed on first use from PyPI (the pinned wheel), loaded once
//! a process and checked ([`Onednn::get`]), what its CPU runs ([`Onednn::isa_name`]), and
//! bfloat16's emulation switch ([`emulate_bf16`]).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};

use super::ffi::{self, Api, Handle};

/// The oneDNN release uga loads and is tested against (PyPI's `onednn-cpu-gomp`, whose
/// wheel of this version holds `libdnnl.so.3.2`).
pub const ONEDNN_WHEEL: &str = "onednn-cpu-gomp==2023.2.0";
const ONEDNN_VERSION: (i32, i32) = (3, 2);

/// Where uga installs oneDNN: `$UGA_HOME/onednn` (a pip `--prefix`).
pub fn install_dir() -> PathBuf {
    crate::uga_home().join("onednn")
}

/// The library `UGA_ONEDNN_LIB` names, if it is set and not empty.
fn library_from_env() -> Option<PathBuf> {
    std::env::var_os("UGA_ONEDNN_LIB").filter(|p| !p.is_empty()).map(PathBuf::from)
}

/// The library to load: `UGA_ONEDNN_LIB`, else the installed one.
fn library_path() -> PathBuf {
    library_from_env().unwrap_or_else(|| install_dir().join("lib").join("libdnnl.so.3"))
}

/// Whether [`Onednn::get`] would load without installing: `UGA_ONEDNN_LIB` names a library
/// (loading then says whether it is one), or the installed one is there.
pub fn installed() -> bool {
    library_from_env().is_some() || library_path().exists()
}

static EMULATE_BF16: AtomicBool = AtomicBool::new(false);

/// From now on, bfloat16 networks run on float32 kernels with every operand rounded to
/// bfloat16 first: bfloat16's numbers (the products exact, float32 accumulation; only the
/// summation order can differ from oneDNN's bfloat16 kernels) on any CPU, on float32's
/// kernels plus a widening copy of each operand: a check of the numbers, not bfloat16's speed.
/// For checking what bfloat16 does to gradients and learning where the CPU has no bfloat16
/// instructions; `UGA_ONEDNN_BF16=emulate` asks the same of a process.
pub fn emulate_bf16() {
    EMULATE_BF16.store(true, Ordering::Relaxed);
}

/// What this process's `UGA_ONEDNN_BF16` asks for: `Ok(true)` for `emulate`, `Ok(false)`
/// unset or empty; any other value is `Err`, a line naming it for the caller to show
/// (emulation stays off).
pub fn bf16_env() -> Result<bool, &'static str> {
    static FROM_ENV: OnceLock<Result<bool, String>> = OnceLock::new();
    let parsed = FROM_ENV.get_or_init(|| match std::env::var_os("UGA_ONEDNN_BF16") {
        None => Ok(false),
        Some(v) if v.is_empty() => Ok(false),
        Some(v) if v == "emulate" => Ok(true),
        Some(v) => Err(format!(
            "UGA_ONEDNN_BF16={:?} is not understood (its one value is `emulate`); ignored",
            v.to_string_lossy()
        )),
    });
    parsed.as_ref().copied().map_err(String::as_str)
}

/// Whether bfloat16 networks made now are emulated ([`emulate_bf16`], [`bf16_env`]).
pub fn bf16_emulated() -> bool {
    EMULATE_BF16.load(Ordering::Relaxed) || bf16_env() == Ok(true)
}

/// A loaded oneDNN with one CPU engine and stream.
pub struct Onednn {
    pub api: Api,
    pub(super) engine: Handle,
    pub(super) stream: Mutex<Handle>,
    /// `dnnl_get_effective_cpu_isa()`.
    pub isa: i32,
    pub version: String,
}

// SAFETY: oneDNN engines are thread-safe; the stream is used under its mutex only.
unsafe impl Send for Onednn {}
unsafe impl Sync for Onednn {}

static LOADED: OnceLock<Result<Onednn, String>> = OnceLock::new();

impl Onednn {
    /// The process's oneDNN, installed (first use) and loaded once; the error says why not.
    pub fn get() -> Result<&'static Onednn, String> {
        LOADED.get_or_init(Self::load).as_ref().map_err(Clone::clone)
    }

    fn load() -> Result<Onednn, String> {
        if !installed() {
            install()?;
        }
        let path = library_path();
        let api = Api::load(&path)?;
        // SAFETY: dnnl_version returns a pointer to a static struct.
        let v = unsafe { &*(api.version)() };
        if (v.major, v.minor) < ONEDNN_VERSION || v.major != ONEDNN_VERSION.0 {
            return Err(format!(
                "{} is oneDNN {}.{}.{}; uga needs {}.{} or a later 3.x",
                path.display(),
                v.major,
                v.minor,
                v.patch,
                ONEDNN_VERSION.0,
                ONEDNN_VERSION.1
            ));
        }
        let version = format!("{}.{}.{}", v.major, v.minor, v.patch);
        let mut engine: Handle = std::ptr::null_mut();
        let mut stream: Handle = std::ptr::null_mut();
        // SAFETY: out-pointers to locals; the engine outlives the stream (both live forever).
        unsafe {
            check((api.engine_create)(&mut engine, ffi::CPU, 0), "engine_create")?;
            check((api.stream_create)(&mut stream, engine, 1), "stream_create")?;
        }
        // SAFETY: no arguments.
        let isa = unsafe { (api.get_effective_cpu_isa)() };
        Ok(Onednn { api, engine, stream: Mutex::new(stream), isa, version })
    }

    /// Whether this CPU runs bfloat16 products natively (oneDNN's effective ISA has
    /// AVX512-BF16, AMX or AVX2-VNNI-2).
    pub fn has_bf16(&self) -> bool {
        self.has(ffi::ISA_AVX512_CORE_BF16) || self.has(ffi::ISA_AVX2_VNNI_2)
    }

    /// Whether bfloat16 runs on this CPU's bfloat16 kernels: it has them and emulation
    /// ([`emulate_bf16`]) is off. What a bfloat16 timing needs.
    pub fn runs_bf16_kernels(&self) -> bool {
        self.has_bf16() && !bf16_emulated()
    }

    /// Whether its ISA has AMX tiles.
    pub fn has_amx(&self) -> bool {
        self.has(ffi::ISA_AVX512_CORE_AMX)
    }

    /// A short name of the ISA, for notices and benchmarks.
    pub fn isa_name(&self) -> &'static str {
        if self.has_amx() {
            "avx512_core_amx"
        } else if self.has(ffi::ISA_AVX512_CORE_BF16) {
            "avx512_core_bf16"
        } else if self.has(0x27) {
            "avx512_core"
        } else if self.has(ffi::ISA_AVX2_VNNI_2) {
            "avx2_vnni_2"
        } else if self.has(0x7) {
            "avx2"
        } else {
            "older than avx2"
        }
    }

    fn has(&self, bits: i32) -> bool {
        self.isa & bits == bits
    }
}

/// Installs the pinned wheel into [`install_dir`] under the install lock.
fn install() -> Result<(), String> {
    let dir = install_dir();
    let _lock = crate::env::python::install_lock(&dir)?;
    if dir.join("lib").join("libdnnl.so.3").exists() {
        return Ok(());
    }
    crate::env::python::notice(&format!(
        "installing oneDNN ({ONEDNN_WHEEL}) into {} (first use only)",
        dir.display()
    ));
    crate::env::python::install_group("onednn", &dir, crate::env::python::Location::Prefix)
        .map_err(|e| e.to_string())
}

/// A oneDNN status as a Rust error naming the call.
pub(super) fn check(status: ffi::Status, what: &str) -> Result<(), String> {
    if status == ffi::SUCCESS {
        Ok(())
    } else {
        Err(format!("oneDNN dnnl_{what} failed (status {status})"))
    }
}
