//! Row-major f32 GEMM for the learner's hand-written CPU steps (`sac_cpu`, `reed_cpu`).
//!
//! libtorch's CPU build carries Intel MKL inside `libtorch_cpu` and runs `torch.mm` on it; its
//! Fortran `sgemm_` is exported, so it is looked up once at run time (`dlsym`) and called
//! directly — the same kernel PyTorch uses, without libtorch's per-op dispatch, allocation
//! and autograd bookkeeping around it. A libtorch without it (a build on another BLAS) falls
//! back to `matrixmultiply` (one thread). MKL runs on the threads libtorch was given
//! (`tch::set_num_threads` sets its count) and is deterministic for a fixed count.

use std::sync::OnceLock;

/// MKL's LP64 `sgemm_`: column-major `C = α·op(A)·op(B) + β·C`.
type FortranSgemm = unsafe extern "C" fn(
    transa: *const u8,
    transb: *const u8,
    m: *const i32,
    n: *const i32,
    k: *const i32,
    alpha: *const f32,
    a: *const f32,
    lda: *const i32,
    b: *const f32,
    ldb: *const i32,
    beta: *const f32,
    c: *mut f32,
    ldc: *const i32,
);

fn mkl_sgemm() -> Option<FortranSgemm> {
    static SGEMM: OnceLock<Option<FortranSgemm>> = OnceLock::new();
    *SGEMM.get_or_init(|| {
        // libtorch_cpu is linked into every binary of this crate; make sure it is loaded
        // before looking into the process's symbols.
        let _ = tch::utils::has_mkl();
        // SAFETY: dlsym with RTLD_DEFAULT and a NUL-terminated name; a non-null result is the
        // address of MKL's `sgemm_`, whose C signature is `FortranSgemm` (LP64: 32-bit ints).
        let f = unsafe { libc::dlsym(libc::RTLD_DEFAULT, c"sgemm_".as_ptr()) };
        (!f.is_null()).then(|| unsafe { std::mem::transmute::<*mut libc::c_void, FortranSgemm>(f) })
    })
}

/// Which GEMM [`gemm`] runs: `"mkl"` (libtorch's) or `"matrixmultiply"`.
pub fn backend() -> &'static str {
    if mkl_sgemm().is_some() { "mkl" } else { "matrixmultiply" }
}

/// C (m × n) = op(A) (m × k) · op(B) (k × n) + β·C, all row-major and dense; `a_t`: A is stored
/// k × m; `b_t`: B is stored n × k.
#[allow(clippy::too_many_arguments)]
pub fn gemm(m: usize, k: usize, n: usize, a: &[f32], a_t: bool, b: &[f32], b_t: bool, beta: f32, c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm shapes");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].iter_mut().for_each(|v| *v *= beta);
        return;
    }
    match mkl_sgemm() {
        Some(sgemm) if m.max(n).max(k) < i32::MAX as usize => {
            // Row-major C = op(A)·op(B) is column-major Cᵀ = op(B)ᵀ·op(A)ᵀ: a row-major
            // matrix read column-major is its transpose, so B comes first and keeps its flag.
            let (tb, ldb) = if b_t { (b'T', k) } else { (b'N', n) };
            let (ta, lda) = if a_t { (b'T', m) } else { (b'N', k) };
            let (mm, nn, kk) = (n as i32, m as i32, k as i32);
            let (lda, ldb, ldc) = (lda as i32, ldb as i32, n as i32);
            // SAFETY: the assert above bounds every element the leading dimensions reach; all
            // pointers are valid for the call's duration and C does not alias A or B (&mut).
            unsafe {
                sgemm(&tb, &ta, &mm, &nn, &kk, &1.0, b.as_ptr(), &ldb, a.as_ptr(), &lda, &beta, c.as_mut_ptr(), &ldc)
            }
        }
        _ => {
            let (rsa, csa) = if a_t { (1, m as isize) } else { (k as isize, 1) };
            let (rsb, csb) = if b_t { (1, k as isize) } else { (n as isize, 1) };
            // SAFETY: the assert above bounds every element the strides reach.
            unsafe {
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    1.0,
                    a.as_ptr(),
                    rsa,
                    csa,
                    b.as_ptr(),
                    rsb,
                    csb,
                    beta,
                    c.as_mut_ptr(),
                    n as isize,
                    1,
                )
            }
        }
    }
}

/// The elements of a dense CPU f32 tensor, for the hand-written steps to read and write in
/// place (no copy in or out of libtorch).
///
/// # Safety
/// While the slice lives, nothing else may read or write the tensor's storage: no other slice
/// from this function over it, no libtorch op on it (or on a view or shallow clone of it).
// (`&Tensor` in, `&mut` out: the storage is libtorch's, shared by every shallow clone, and
// exclusivity is the caller's promise above, not the borrow checker's.)
#[allow(clippy::mut_from_ref)]
pub unsafe fn tensor_f32(t: &tch::Tensor) -> &mut [f32] {
    assert!(
        t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float && t.is_contiguous(),
        "a dense CPU f32 tensor"
    );
    let n = t.numel();
    if n == 0 {
        return &mut [];
    }
    // SAFETY: a contiguous f32 CPU tensor holds `numel` f32s from its data pointer; the
    // caller guarantees exclusive access for 'a.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every transpose combination against a plain triple loop, with β = 0 and β = 1.
    #[test]
    fn gemm_is_the_row_major_product_for_every_transpose() {
        let (m, k, n) = (5, 7, 3);
        let val = |i: usize| ((i * 37 % 11) as f32 - 5.0) * 0.25;
        let a: Vec<f32> = (0..m * k).map(val).collect();
        let b: Vec<f32> = (0..k * n).map(|i| val(i + 3)).collect();
        for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
            let at = |i: usize, j: usize| if a_t { a[j * m + i] } else { a[i * k + j] };
            let bt = |i: usize, j: usize| if b_t { b[j * k + i] } else { b[i * n + j] };
            for beta in [0.0, 1.0] {
                let mut c: Vec<f32> = (0..m * n).map(|i| val(i + 5)).collect();
                let want: Vec<f32> = (0..m * n)
                    .map(|ij| {
                        let (i, j) = (ij / n, ij % n);
                        beta * c[ij] + (0..k).map(|l| at(i, l) * bt(l, j)).sum::<f32>()
                    })
                    .collect();
                gemm(m, k, n, &a, a_t, &b, b_t, beta, &mut c);
                for (x, y) in c.iter().zip(&want) {
                    assert!((x - y).abs() < 1e-5, "a_t {a_t} b_t {b_t} beta {beta}: {x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn libtorchs_mkl_is_found_on_x86() {
        if cfg!(target_arch = "x86_64") && tch::utils::has_mkl() {
            assert_eq!(backend(), "mkl");
        }
    }
}
