//! The few functions of oneDNN's C API (v3) that uga calls, resolved from `libdnnl.so.3` at run
//! time with libloading, so that `cargo build` needs no C toolchain and no oneDNN. Names,
//! argument orders and constants are those of `oneapi/dnnl/dnnl.h` and `dnnl_types.h` of
//! oneDNN 3.2 (the constants checked against a C program built on those headers).

use std::ffi::{c_char, c_int, c_uint, c_void};
use std::path::Path;

pub type Status = c_int;
pub type Handle = *mut c_void;
pub type Dims = [i64; 12];

pub const SUCCESS: Status = 0;
pub const CPU: c_int = 1;

// dnnl_data_type_t
pub const UNDEF: c_int = 0;
pub const BF16: c_int = 2;
pub const F32: c_int = 3;

// dnnl_format_tag_t
pub const TAG_ANY: c_int = 1;
pub const TAG_A: c_int = 2;
pub const TAG_AB: c_int = 3; // nc
pub const TAG_BA: c_int = 14; // io: Burn's Linear weight [in, out] as oneDNN's [out, in]
pub const TAG_ABCD: c_int = 5; // nchw, oihw
pub const TAG_ACDB: c_int = 22; // nhwc

// dnnl_prop_kind_t, dnnl_alg_kind_t
pub const FORWARD_TRAINING: c_int = 64;
pub const CONVOLUTION_DIRECT: c_int = 1;
pub const POOLING_MAX: c_int = 0x1ff;
pub const ELTWISE_RELU: c_int = 0x20;

// dnnl_query_t
pub const QUERY_IMPL_INFO_STR: c_int = 8;
pub const QUERY_WEIGHTS_MD: c_int = 131;
pub const QUERY_DIFF_WEIGHTS_MD: c_int = 132;
pub const QUERY_WORKSPACE_MD: c_int = 135;

// DNNL_ARG_*
pub const ARG_SRC: c_int = 1;
pub const ARG_DST: c_int = 17;
pub const ARG_WORKSPACE: c_int = 64;
pub const ARG_WEIGHTS: c_int = 33;
pub const ARG_BIAS: c_int = 41;
pub const ARG_DIFF_SRC: c_int = 129;
pub const ARG_DIFF_DST: c_int = 145;
pub const ARG_DIFF_WEIGHTS: c_int = 161;
pub const ARG_DIFF_BIAS: c_int = 169;

// dnnl_cpu_isa_t: bit sets, each ISA holding the bits of those below it.
pub const ISA_AVX512_CORE_BF16: c_int = 0xe7;
pub const ISA_AVX2_VNNI_2: c_int = 0x1f;
pub const ISA_AVX512_CORE_AMX: c_int = 0xfef;

#[repr(C)]
pub struct Version {
    pub major: c_int,
    pub minor: c_int,
    pub patch: c_int,
    pub hash: *const c_char,
    pub cpu_runtime: c_uint,
    pub gpu_runtime: c_uint,
}

#[repr(C)]
pub struct ExecArg {
    pub arg: c_int,
    pub memory: Handle,
}

/// The resolved functions; the library stays loaded as long as this lives.
pub struct Api {
    _lib: libloading::Library,
    pub version: unsafe extern "C" fn() -> *const Version,
    pub get_effective_cpu_isa: unsafe extern "C" fn() -> c_int,
    pub engine_create: unsafe extern "C" fn(*mut Handle, c_int, usize) -> Status,
    pub stream_create: unsafe extern "C" fn(*mut Handle, Handle, c_uint) -> Status,
    pub stream_wait: unsafe extern "C" fn(Handle) -> Status,
    pub memory_desc_create_with_tag:
        unsafe extern "C" fn(*mut Handle, c_int, *const i64, c_int, c_int) -> Status,
    pub memory_desc_destroy: unsafe extern "C" fn(Handle) -> Status,
    pub memory_desc_get_size: unsafe extern "C" fn(Handle) -> usize,
    pub memory_desc_clone: unsafe extern "C" fn(*mut Handle, Handle) -> Status,
    pub memory_desc_equal: unsafe extern "C" fn(Handle, Handle) -> c_int,
    pub memory_create: unsafe extern "C" fn(*mut Handle, Handle, Handle, *mut c_void) -> Status,
    pub memory_destroy: unsafe extern "C" fn(Handle) -> Status,
    #[allow(clippy::type_complexity)]
    pub convolution_forward_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        c_int,
        Handle,
        Handle,
        Handle,
        Handle,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        Handle,
    ) -> Status,
    #[allow(clippy::type_complexity)]
    pub convolution_backward_data_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        Handle,
        Handle,
        Handle,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        Handle,
        Handle,
    ) -> Status,
    #[allow(clippy::type_complexity)]
    pub convolution_backward_weights_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        Handle,
        Handle,
        Handle,
        Handle,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        Handle,
        Handle,
    ) -> Status,
    #[allow(clippy::type_complexity)]
    pub inner_product_forward_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        Handle,
        Handle,
        Handle,
        Handle,
        Handle,
    ) -> Status,
    pub inner_product_backward_data_primitive_desc_create:
        unsafe extern "C" fn(*mut Handle, Handle, Handle, Handle, Handle, Handle, Handle) -> Status,
    #[allow(clippy::type_complexity)]
    pub inner_product_backward_weights_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        Handle,
        Handle,
        Handle,
        Handle,
        Handle,
        Handle,
    ) -> Status,
    #[allow(clippy::type_complexity)]
    pub pooling_forward_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        c_int,
        Handle,
        Handle,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        Handle,
    ) -> Status,
    #[allow(clippy::type_complexity)]
    pub pooling_backward_primitive_desc_create: unsafe extern "C" fn(
        *mut Handle,
        Handle,
        c_int,
        Handle,
        Handle,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        *const i64,
        Handle,
        Handle,
    ) -> Status,
    pub reorder_primitive_desc_create:
        unsafe extern "C" fn(*mut Handle, Handle, Handle, Handle, Handle, Handle) -> Status,
    pub primitive_attr_create: unsafe extern "C" fn(*mut Handle) -> Status,
    pub primitive_attr_destroy: unsafe extern "C" fn(Handle) -> Status,
    pub primitive_attr_set_post_ops: unsafe extern "C" fn(Handle, Handle) -> Status,
    pub post_ops_create: unsafe extern "C" fn(*mut Handle) -> Status,
    pub post_ops_destroy: unsafe extern "C" fn(Handle) -> Status,
    pub post_ops_append_eltwise: unsafe extern "C" fn(Handle, c_int, f32, f32) -> Status,
    pub post_ops_append_sum: unsafe extern "C" fn(Handle, f32, i32, c_int) -> Status,
    pub primitive_desc_query_md: unsafe extern "C" fn(Handle, c_int, c_int) -> Handle,
    pub primitive_desc_query: unsafe extern "C" fn(Handle, c_int, c_int, *mut c_void) -> Status,
    pub primitive_desc_destroy: unsafe extern "C" fn(Handle) -> Status,
    pub primitive_create: unsafe extern "C" fn(*mut Handle, Handle) -> Status,
    pub primitive_destroy: unsafe extern "C" fn(Handle) -> Status,
    pub primitive_execute: unsafe extern "C" fn(Handle, Handle, c_int, *const ExecArg) -> Status,
    /// OpenMP's (the wheel's oneDNN runs on GNU OpenMP, loaded with it): the threads of the
    /// calling thread's next parallel regions. None for a oneDNN on another threading runtime.
    pub omp_set_num_threads: Option<unsafe extern "C" fn(c_int)>,
    /// GNU OpenMP's `GOMP_parallel` (what `#pragma omp parallel` compiles to), and who a
    /// thread is in the team: uga's own work between oneDNN's calls on oneDNN's threads.
    pub gomp: Option<Gomp>,
}

/// GNU OpenMP's parallel region and team queries.
#[derive(Clone, Copy)]
pub struct Gomp {
    /// `void GOMP_parallel(void (*fn)(void *), void *data, unsigned num_threads, unsigned flags)`:
    /// runs `fn(data)` on every thread of a new team (the caller's included), then returns.
    pub parallel: unsafe extern "C" fn(unsafe extern "C" fn(*mut c_void), *mut c_void, u32, u32),
    pub thread_num: unsafe extern "C" fn() -> c_int,
    pub num_threads: unsafe extern "C" fn() -> c_int,
}

impl Api {
    /// Loads `path` and resolves every function, or says which one is missing.
    pub fn load(path: &Path) -> Result<Self, String> {
        // SAFETY: loading a shared library runs its initializers; libdnnl's only set up its
        // own state.
        let lib = unsafe { libloading::Library::new(path) }
            .map_err(|e| format!("cannot load {}: {e}", path.display()))?;
        macro_rules! sym {
            ($name:literal) => {{
                // SAFETY: the symbol's type is the one dnnl.h declares for it.
                let s = unsafe { lib.get(concat!("dnnl_", $name, "\0").as_bytes()) }
                    .map_err(|e| format!("{} has no dnnl_{}: {e}", path.display(), $name))?;
                *s
            }};
        }
        Ok(Self {
            version: sym!("version"),
            get_effective_cpu_isa: sym!("get_effective_cpu_isa"),
            engine_create: sym!("engine_create"),
            stream_create: sym!("stream_create"),
            stream_wait: sym!("stream_wait"),
            memory_desc_create_with_tag: sym!("memory_desc_create_with_tag"),
            memory_desc_destroy: sym!("memory_desc_destroy"),
            memory_desc_get_size: sym!("memory_desc_get_size"),
            memory_desc_clone: sym!("memory_desc_clone"),
            memory_desc_equal: sym!("memory_desc_equal"),
            memory_create: sym!("memory_create"),
            memory_destroy: sym!("memory_destroy"),
            convolution_forward_primitive_desc_create: sym!(
                "convolution_forward_primitive_desc_create"
            ),
            convolution_backward_data_primitive_desc_create: sym!(
                "convolution_backward_data_primitive_desc_create"
            ),
            convolution_backward_weights_primitive_desc_create: sym!(
                "convolution_backward_weights_primitive_desc_create"
            ),
            inner_product_forward_primitive_desc_create: sym!(
                "inner_product_forward_primitive_desc_create"
            ),
            inner_product_backward_data_primitive_desc_create: sym!(
                "inner_product_backward_data_primitive_desc_create"
            ),
            inner_product_backward_weights_primitive_desc_create: sym!(
                "inner_product_backward_weights_primitive_desc_create"
            ),
            pooling_forward_primitive_desc_create: sym!("pooling_forward_primitive_desc_create"),
            pooling_backward_primitive_desc_create: sym!("pooling_backward_primitive_desc_create"),
            reorder_primitive_desc_create: sym!("reorder_primitive_desc_create"),
            primitive_attr_create: sym!("primitive_attr_create"),
            primitive_attr_destroy: sym!("primitive_attr_destroy"),
            primitive_attr_set_post_ops: sym!("primitive_attr_set_post_ops"),
            post_ops_create: sym!("post_ops_create"),
            post_ops_destroy: sym!("post_ops_destroy"),
            post_ops_append_eltwise: sym!("post_ops_append_eltwise"),
            post_ops_append_sum: sym!("post_ops_append_sum"),
            primitive_desc_query_md: sym!("primitive_desc_query_md"),
            primitive_desc_query: sym!("primitive_desc_query"),
            primitive_desc_destroy: sym!("primitive_desc_destroy"),
            primitive_create: sym!("primitive_create"),
            primitive_destroy: sym!("primitive_destroy"),
            primitive_execute: sym!("primitive_execute"),
            // SAFETY: OpenMP declares `void omp_set_num_threads(int)`.
            omp_set_num_threads: unsafe { lib.get(b"omp_set_num_threads\0") }.ok().map(|s| *s),
            // SAFETY: the types GNU OpenMP declares for them.
            gomp: unsafe {
                match (
                    lib.get(b"GOMP_parallel\0"),
                    lib.get(b"omp_get_thread_num\0"),
                    lib.get(b"omp_get_num_threads\0"),
                ) {
                    (Ok(parallel), Ok(thread_num), Ok(num_threads)) => Some(Gomp {
                        parallel: *parallel,
                        thread_num: *thread_num,
                        num_threads: *num_threads,
                    }),
                    _ => None,
                }
            },
            _lib: lib,
        })
    }
}
