//! ATen ops whose scalar arguments tch's generated API fixes: a few lines of
//! C++ (`cpp/torch_ops.cc`) call ATen directly, at full speed and with
//! autograd, and hand the result back as a tch tensor.

use tch::Tensor;

/// Makes glibc's malloc keep freed memory for reuse instead of handing
/// every block over 32 MB back to the kernel: network activations of tens
/// of MB are otherwise mapped and page-faulted again on every layer of
/// every call (`../shared/reference/toolchain.md`; measured by
/// `cargo bench --bench generate`). Call once at start-up, before any
/// thread allocates. The price is that the process keeps its peak heap.
pub fn keep_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters; it is thread-safe in glibc.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}
use torch_sys::C_tensor;

extern "C" {
    fn chdmesh_leaky_relu(
        x: *const C_tensor,
        slope: f64,
        err: *mut u8,
        cap: usize,
    ) -> *mut C_tensor;
}

/// `at::leaky_relu(x, slope)`: tch's `leaky_relu` is fixed at slope 0.01.
pub fn leaky_relu(x: &Tensor, slope: f64) -> Tensor {
    let mut err = [0u8; 512];
    // SAFETY: `x.as_ptr()` is a live at::Tensor for the call; the shim returns
    // a new heap at::Tensor (owned by the returned Tensor) or null on error.
    let out = unsafe { chdmesh_leaky_relu(x.as_ptr(), slope, err.as_mut_ptr(), err.len()) };
    if out.is_null() {
        let end = err.iter().position(|&b| b == 0).unwrap_or(err.len());
        panic!(
            "at::leaky_relu failed: {}",
            String::from_utf8_lossy(&err[..end])
        );
    }
    // SAFETY: non-null results are fresh tensors whose ownership passes to us.
    unsafe { Tensor::from_ptr(out) }
}
