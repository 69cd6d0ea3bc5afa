//! Row-major f32 GEMM for the learner's hand-written CPU steps (`sac_cpu`, `reed_cpu`).
//!
//! libtorch's CPU build carries Intel MKL inside `libtorch_cpu` and runs `torch.mm` on it; its
//! Fortran `sgemm_` is exported, so it is looked up once at run time (`dlsym`) and called
//! directly — the same kernel PyTorch uses, without libtorch's per-op dispatch, allocation
//! and autograd bookkeeping around it. A libtorch without it (a build on another BLAS) falls
//! back to `matrixmultiply` (one thread). MKL runs on the threads libtorch was given
//! (`tch::set_num_threads` sets its count) and is deterministic for a fixed count.

use std::cell::RefCell;
use std::sync::OnceLock;
use std::time::Instant;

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

/// MKL's LP64 `gemm_bf16bf16f32_`: `sgemm_` with bfloat16 A and B (as u16 bits), f32
/// accumulation and C (AMX tiles where the CPU has them).
type FortranGemmBf16 = unsafe extern "C" fn(
    transa: *const u8,
    transb: *const u8,
    m: *const i32,
    n: *const i32,
    k: *const i32,
    alpha: *const f32,
    a: *const u16,
    lda: *const i32,
    b: *const u16,
    ldb: *const i32,
    beta: *const f32,
    c: *mut f32,
    ldc: *const i32,
);

/// The address of `name` among the process's loaded symbols, if any.
fn symbol(name: &std::ffi::CStr) -> Option<*mut libc::c_void> {
    // libtorch_cpu is linked into every binary of this crate; make sure it is loaded before
    // looking into the process's symbols.
    let _ = tch::utils::has_mkl();
    // SAFETY: dlsym with RTLD_DEFAULT and a NUL-terminated name.
    let f = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
    (!f.is_null()).then_some(f)
}

fn mkl_sgemm() -> Option<FortranSgemm> {
    static SGEMM: OnceLock<Option<FortranSgemm>> = OnceLock::new();
    // SAFETY: MKL's `sgemm_` has the C signature `FortranSgemm` (LP64: 32-bit ints).
    *SGEMM.get_or_init(|| symbol(c"sgemm_").map(|f| unsafe { std::mem::transmute::<_, FortranSgemm>(f) }))
}

/// Makes MKL's products on the calling thread use `n` threads (MKL's
/// `mkl_set_num_threads_local`, which overrides the process's count for this thread only; 0
/// goes back to the process's) and returns the thread's setting before (0: none). Nothing
/// without MKL (`matrixmultiply` is single-threaded). REED's SPR step runs on one: its
/// products are a few rows a member, which a second thread only slows.
pub fn set_thread_local_threads(n: i32) -> i32 {
    // (libtorch's MKL exports only the Fortran entry, under every spelling at one address:
    // the count by reference.)
    type SetLocal = unsafe extern "C" fn(n: *const i32) -> i32;
    static SET: OnceLock<Option<SetLocal>> = OnceLock::new();
    // SAFETY: MKL's `mkl_set_num_threads_local_` takes a pointer to a C int, returns one.
    let set = *SET.get_or_init(|| {
        symbol(c"mkl_set_num_threads_local_").map(|f| unsafe { std::mem::transmute::<_, SetLocal>(f) })
    });
    let n = n.max(0);
    // SAFETY: a pointer to a live int.
    set.map_or(0, |set| unsafe { set(&n) })
}

/// Keeps the buffers a run frees in the process's heap rather than giving them back to the
/// kernel (glibc's `M_MMAP_THRESHOLD` at its 32 MiB maximum, `M_TRIM_THRESHOLD` at 512 MiB),
/// once per process. For runs on two threads or more (`core::device`, and `reed-bench` where it
/// measures them).
///
/// Why: a SAC update's activations and gradients are buffers of 256 KiB and more (a 256 × 256
/// layer at batch 256), above glibc's first mmap threshold, so each came from a fresh mmap and
/// went back with munmap, every update. With the twin critics on two threads
/// (`sac::cpu::both`) each munmap also stops the other core to flush its TLB, and on this VM
/// that made the update often slower apart than on one thread. `reed-bench sac-update
/// --hidden 256 --batch 256 --apart`, 150 updates, alternated five times, the machine alone,
/// 2026-12-24: 8.4–11.2 ms and ~150 000 page faults as glibc comes, 5.5–7.5 ms and ~20 000
/// with both settings (given as `MALLOC_*_` variables; either alone does not do it: the trim
/// threshold alone turns off the mmap threshold's own growth, 1.2 M faults); from this
/// function, 5.9–7.0 ms (once 11.0) against 9.3–11.0 ms on one thread. A run's numbers do
/// not change (a tiny two-thread REED run is the same run with it and without). One thread
/// keeps glibc's defaults: it made no difference there, and that path stays what it was.
/// What is kept is at most the run's own peak, never handed back.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // SAFETY: `mallopt` only sets the allocator's parameters (under its own lock).
            let set = unsafe {
                [libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20), libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20)]
            };
            if set.contains(&0) {
                tracing::warn!("glibc refused the heap settings for two threads (mallopt): the update may run slower");
            }
        });
    }
}

/// MKL's products on the calling thread on one thread ([`set_thread_local_threads`]) until
/// the guard drops, then the thread's setting before again.
#[must_use = "the setting goes back when the guard drops"]
pub struct OneThreadHere {
    before: i32,
}

pub fn one_thread_here() -> OneThreadHere {
    OneThreadHere { before: set_thread_local_threads(1) }
}

impl Drop for OneThreadHere {
    fn drop(&mut self) {
        set_thread_local_threads(self.before);
    }
}

fn mkl_gemm_bf16() -> Option<FortranGemmBf16> {
    static GEMM: OnceLock<Option<FortranGemmBf16>> = OnceLock::new();
    // SAFETY: MKL's `gemm_bf16bf16f32_` has the C signature `FortranGemmBf16` (LP64).
    *GEMM.get_or_init(|| symbol(c"gemm_bf16bf16f32_").map(|f| unsafe { std::mem::transmute::<_, FortranGemmBf16>(f) }))
}

/// f32 → bfloat16 bits, rounding to nearest even as `tensor.to(torch.bfloat16)` does (a NaN
/// stays a NaN).
pub fn to_bf16(src: &[f32], dst: &mut Vec<u16>) {
    dst.clear();
    dst.resize(src.len(), 0);
    // (Selects, not branches, over a resized buffer: the loop vectorises.)
    for (d, &x) in dst.iter_mut().zip(src) {
        let bits = x.to_bits();
        let rounded = (bits.wrapping_add(0x7fff + ((bits >> 16) & 1)) >> 16) as u16;
        let quiet_nan = ((bits >> 16) | 0x40) as u16;
        *d = if x.is_nan() { quiet_nan } else { rounded };
    }
}

/// [`gemm`] with bfloat16 A and B (from [`to_bf16`]) and f32 accumulation and C: MKL's
/// `gemm_bf16bf16f32`, else the bf16 values widened and [`gemm`].
#[allow(clippy::too_many_arguments)]
pub fn gemm_bf16(m: usize, k: usize, n: usize, a: &[u16], a_t: bool, b: &[u16], b_t: bool, beta: f32, c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm shapes");
    match (mkl_gemm_bf16(), fortran_args(m, k, n, a_t, b_t)) {
        (Some(g), Some((tb, ta, mm, nn, kk, ldb, lda, ldc))) => {
            // SAFETY: as in `gemm`.
            unsafe { g(&tb, &ta, &mm, &nn, &kk, &1.0, b.as_ptr(), &ldb, a.as_ptr(), &lda, &beta, c.as_mut_ptr(), &ldc) }
        }
        _ => gemm(m, k, n, &from_bf16(a), a_t, &from_bf16(b), b_t, beta, c),
    }
}

/// The column-major arguments of a Fortran GEMM for row-major C (m × n) = op(A)·op(B):
/// row-major C is column-major Cᵀ = op(B)ᵀ·op(A)ᵀ (a row-major matrix read column-major is
/// its transpose), so B comes first and keeps its flag. `(transb, transa, m', n', k', ldb,
/// lda, ldc)`, or `None` where a size does not fit MKL's 32-bit ints or is 0.
#[allow(clippy::type_complexity)]
fn fortran_args(m: usize, k: usize, n: usize, a_t: bool, b_t: bool) -> Option<(u8, u8, i32, i32, i32, i32, i32, i32)> {
    if m == 0 || n == 0 || k == 0 || m.max(n).max(k) >= i32::MAX as usize {
        return None;
    }
    let (tb, ldb) = if b_t { (b'T', k) } else { (b'N', n) };
    let (ta, lda) = if a_t { (b'T', m) } else { (b'N', k) };
    Some((tb, ta, n as i32, m as i32, k as i32, ldb as i32, lda as i32, n as i32))
}

/// bfloat16 bits back to f32 (exact).
pub fn from_bf16(v: &[u16]) -> Vec<f32> {
    v.iter().map(|&h| f32::from_bits(u32::from(h) << 16)).collect()
}

/// Which GEMM [`gemm`] runs: `"mkl"` (libtorch's) or `"matrixmultiply"`.
/// Whether this CPU multiplies bfloat16 natively (AVX512-BF16, which every AMX CPU has too; on
/// ARM, FEAT_BF16). Without it MKL's and libtorch's bfloat16 products are emulated, and slower
/// than f32 — on an AMD EPYC (Zen 3) here, libtorch's bf16-matmul SAC update took 12.5× its f32
/// time at the quick shapes and 26× at the paper's (`bench/learner_speed.sh`, 2026-12-19).
pub fn native_bf16() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
    }
    #[cfg(target_arch = "aarch64")]
    {
        std::arch::is_aarch64_feature_detected!("bf16")
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

pub fn backend() -> &'static str {
    if mkl_sgemm().is_some() { "mkl" } else { "matrixmultiply" }
}

/// One call of [`gemm`] as it was made: its shape and layout (what its time depends on).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GemmShape {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub a_t: bool,
    pub b_t: bool,
    /// β ≠ 0: the product is added to C.
    pub accumulate: bool,
}

impl GemmShape {
    /// Floating-point operations of the product: a multiply and an add per term.
    pub fn flops(&self) -> f64 {
        2.0 * self.m as f64 * self.k as f64 * self.n as f64
    }
}

/// The [`gemm`] calls a piece of work made on this thread, and the seconds spent inside them.
#[derive(Clone, Debug, Default)]
pub struct GemmTrace {
    pub calls: Vec<GemmShape>,
    pub seconds: f64,
}

thread_local! {
    static TRACE: RefCell<Option<GemmTrace>> = const { RefCell::new(None) };
}

/// Runs `f` recording every [`gemm`] it calls on this thread (`reed-bench floor` counts a
/// workload's FLOPs from it and times each shape alone: the workload's GEMM floor). Not for a
/// run: each call then reads the clock twice.
pub fn trace<R>(f: impl FnOnce() -> R) -> (R, GemmTrace) {
    TRACE.with(|t| *t.borrow_mut() = Some(GemmTrace::default()));
    let out = f();
    (out, TRACE.with(|t| t.borrow_mut().take().unwrap_or_default()))
}

/// C (m × n) = op(A) (m × k) · op(B) (k × n) + β·C, all row-major and dense; `a_t`: A is stored
/// k × m; `b_t`: B is stored n × k.
#[allow(clippy::too_many_arguments)]
pub fn gemm(m: usize, k: usize, n: usize, a: &[f32], a_t: bool, b: &[f32], b_t: bool, beta: f32, c: &mut [f32]) {
    let traced = TRACE.with(|t| t.borrow().is_some()).then(Instant::now);
    gemm_untraced(m, k, n, a, a_t, b, b_t, beta, c);
    if let Some(start) = traced {
        let took = start.elapsed().as_secs_f64();
        TRACE.with(|t| {
            if let Some(t) = t.borrow_mut().as_mut() {
                t.calls.push(GemmShape { m, k, n, a_t, b_t, accumulate: beta != 0.0 });
                t.seconds += took;
            }
        });
    }
}

#[allow(clippy::too_many_arguments)]
fn gemm_untraced(m: usize, k: usize, n: usize, a: &[f32], a_t: bool, b: &[f32], b_t: bool, beta: f32, c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "gemm shapes");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].iter_mut().for_each(|v| *v *= beta);
        return;
    }
    match (mkl_sgemm(), fortran_args(m, k, n, a_t, b_t)) {
        (Some(sgemm), Some((tb, ta, mm, nn, kk, ldb, lda, ldc))) => {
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

/// A linear layer's parameters bound in place for a hand-written step: the VarStore's own
/// `weight` (`[out, in]`) and `bias` tensors (shallow clones) and their names, by which the
/// step hands the gradients to `Optim::step_with`.
pub(crate) struct BoundLinear {
    pub w: tch::Tensor,
    pub b: tch::Tensor,
    pub w_name: String,
    pub b_name: String,
    pub inp: usize,
    pub out: usize,
}

impl BoundLinear {
    /// `{prefix}.weight` and `{prefix}.bias` of `vars`, or `None` without that weight.
    pub fn bind(vars: &std::collections::HashMap<String, tch::Tensor>, prefix: &str) -> Option<BoundLinear> {
        let (w_name, b_name) = (format!("{prefix}.weight"), format!("{prefix}.bias"));
        let w = vars.get(&w_name)?.shallow_clone();
        let b = vars.get(&b_name).unwrap_or_else(|| panic!("`{w_name}` without `{b_name}`")).shallow_clone();
        let size = w.size();
        Some(BoundLinear { w, b, w_name, b_name, inp: size[1] as usize, out: size[0] as usize })
    }
}

/// An MKL VML float function of one argument (`vmsTanh`, `vmsExp`): `r[i] = f(a[i])` for `n`
/// floats, in accuracy `mode`.
type VmsUnary = unsafe extern "C" fn(n: i32, a: *const f32, r: *mut f32, mode: i64);

fn mkl_vms(name: &'static std::ffi::CStr, cache: &'static OnceLock<Option<VmsUnary>>) -> Option<VmsUnary> {
    // SAFETY: MKL's `vms*` functions of one argument have the C signature `VmsUnary` (LP64
    // `MKL_INT` n, `MKL_INT64` mode).
    *cache.get_or_init(|| symbol(name).map(|f| unsafe { std::mem::transmute::<_, VmsUnary>(f) }))
}

/// `f` over `v` in place as libtorch's float kernels call VML (`at::vml`: `VML_HA |
/// VML_FTZDAZ_OFF | VML_ERRMODE_IGNORE`), or `fallback` element by element without MKL.
fn vml_in_place(f: Option<VmsUnary>, v: &mut [f32], fallback: fn(f32) -> f32) {
    const VML_HA: i64 = 0x2;
    const VML_ERRMODE_IGNORE: i64 = 0x100;
    const VML_FTZDAZ_OFF: i64 = 0x14_0000;
    match f {
        Some(f) => {
            for part in v.chunks_mut(i32::MAX as usize) {
                // SAFETY: `part` holds `part.len()` floats; VML reads and writes them in place
                // (`a` and `r` may be the same array).
                unsafe {
                    f(part.len() as i32, part.as_ptr(), part.as_mut_ptr(), VML_HA | VML_FTZDAZ_OFF | VML_ERRMODE_IGNORE)
                }
            }
        }
        None => v.iter_mut().for_each(|x| *x = fallback(*x)),
    }
}

/// tanh in place, as libtorch computes `Tensor::tanh` on the CPU: its float kernel calls MKL
/// VML's `vmsTanh` in high accuracy, whose last bit differs from glibc's `tanhf` for ~40 % of
/// inputs (`tests/reward_cpu.rs`'s `predictions_are_libtorchs_to_the_bit`). Without MKL,
/// `f32::tanh`.
pub fn tanh(v: &mut [f32]) {
    static TANH: OnceLock<Option<VmsUnary>> = OnceLock::new();
    vml_in_place(mkl_vms(c"vmsTanh", &TANH), v, f32::tanh)
}

/// exp in place, as libtorch computes `Tensor::exp` on the CPU (its float kernel calls VML's
/// `vmsExp`, like tanh's; `tests/policy_parity.rs` holds it to libtorch's). Without MKL,
/// `f32::exp`.
pub fn exp(v: &mut [f32]) {
    static EXP: OnceLock<Option<VmsUnary>> = OnceLock::new();
    vml_in_place(mkl_vms(c"vmsExp", &EXP), v, f32::exp)
}

/// The reward and SPR nets' LeakyReLU's negative slope: torch's default, B-Pref's and
/// ml-reed's `nn.LeakyReLU()`.
pub(crate) const LEAKY_SLOPE: f32 = 0.01;

/// LeakyReLU in place.
pub(crate) fn leaky_relu(v: &mut [f32]) {
    v.iter_mut().for_each(|v| *v = if *v > 0.0 { *v } else { LEAKY_SLOPE * *v });
}

/// d ← d · LeakyReLU′(x) in place, libtorch's `leaky_relu_backward` (`x > 0 ? d : d·slope`);
/// `x` the pre-activation or the output, which are positive at the same places. A select, not
/// a branch: a branch kept the loop scalar.
pub(crate) fn leaky_relu_back(d: &mut [f32], x: &[f32]) {
    assert_eq!(d.len(), x.len(), "LeakyReLU backward: sizes");
    d.iter_mut().zip(x).for_each(|(d, &v)| *d = if v > 0.0 { *d } else { LEAKY_SLOPE * *d });
}

/// [`tensor_f32`] read-only, for the hand-written steps' weights and inputs. Each caller holds
/// the contract below for the whole of its step: it runs no libtorch op on a tensor while a
/// view of it lives, and writes (the optimisers' `step_with`, the soft update) only after
/// the views of the step they follow are dropped.
pub(crate) fn view(t: &tch::Tensor) -> &[f32] {
    // SAFETY: the callers' contract above.
    unsafe { tensor_f32(t) }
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
    fn a_trace_records_each_product_on_its_thread_and_nothing_outside_it() {
        let (a, b) = (vec![1.0f32; 6 * 4], vec![1.0f32; 4 * 3]);
        let mut c = vec![0.0f32; 6 * 3];
        gemm(6, 4, 3, &a, false, &b, false, 0.0, &mut c); // before the trace: not recorded
        let ((), t) = trace(|| {
            gemm(6, 4, 3, &a, false, &b, true, 0.0, &mut c);
            gemm(4, 3, 2, &a, true, &b, false, 1.0, &mut c[..8]);
            // Another thread's products are its own.
            std::thread::scope(|s| {
                s.spawn(|| {
                    let mut c2 = vec![0.0f32; 18];
                    gemm(6, 4, 3, &a, false, &b, false, 0.0, &mut c2);
                });
            });
        });
        let shape = |m, k, n, a_t, b_t, accumulate| GemmShape { m, k, n, a_t, b_t, accumulate };
        assert_eq!(t.calls, [shape(6, 4, 3, false, true, false), shape(4, 3, 2, true, false, true)]);
        assert_eq!(t.calls.iter().map(GemmShape::flops).sum::<f64>(), 2.0 * 72.0 + 2.0 * 24.0);
        assert!(t.seconds > 0.0);
        gemm(6, 4, 3, &a, false, &b, false, 0.0, &mut c);
        assert!(trace(|| ()).1.calls.is_empty(), "a finished trace keeps nothing");
    }

    #[test]
    fn the_bf16_gemm_is_the_product_of_the_rounded_inputs() {
        let (m, k, n) = (6, 9, 4);
        let val = |i: usize| ((i * 29 % 13) as f32 - 6.0) * 0.137;
        let a: Vec<f32> = (0..m * k).map(val).collect();
        let b: Vec<f32> = (0..k * n).map(|i| val(i + 2)).collect();
        let (mut ah, mut bh) = (Vec::new(), Vec::new());
        to_bf16(&a, &mut ah);
        to_bf16(&b, &mut bh);
        for (a_t, b_t) in [(false, false), (true, false), (false, true), (true, true)] {
            let mut want = vec![0.0; m * n];
            gemm(m, k, n, &from_bf16(&ah), a_t, &from_bf16(&bh), b_t, 0.0, &mut want);
            let mut c = vec![0.0; m * n];
            gemm_bf16(m, k, n, &ah, a_t, &bh, b_t, 0.0, &mut c);
            for (x, y) in c.iter().zip(&want) {
                assert!((x - y).abs() < 1e-4, "a_t {a_t} b_t {b_t}: {x} vs {y}");
            }
        }
        // Round to nearest, ties to even: 1 + 2⁻⁸ is halfway between 1 and 1 + 2⁻⁷.
        let mut h = Vec::new();
        to_bf16(&[1.0 + 2f32.powi(-8), 1.0 + 3.0 * 2f32.powi(-8), -2.5, f32::NAN], &mut h);
        assert_eq!(&h[..3], &[0x3f80, 0x3f82, 0xc020]);
        assert!(f32::from_bits(u32::from(h[3]) << 16).is_nan());
        let t = tch::Tensor::from_slice(&a).to_kind(tch::Kind::BFloat16).to_kind(tch::Kind::Float);
        assert_eq!(
            from_bf16(&{
                let mut v = Vec::new();
                to_bf16(&a, &mut v);
                v
            }),
            Vec::<f32>::try_from(t).unwrap()
        );
    }

    #[test]
    fn libtorchs_mkl_is_found_on_x86() {
        if cfg!(target_arch = "x86_64") && tch::utils::has_mkl() {
            assert_eq!(backend(), "mkl");
        }
    }

    #[test]
    fn native_bf16_is_what_the_kernel_reports() {
        // Linux's view of the CPU: the `avx512_bf16` flag (x86) or `bf16` feature (ARM).
        let Ok(cpuinfo) = std::fs::read_to_string("/proc/cpuinfo") else { return };
        let flag = if cfg!(target_arch = "aarch64") { "bf16" } else { "avx512_bf16" };
        let listed = cpuinfo
            .lines()
            .filter(|l| l.starts_with("flags") || l.starts_with("Features"))
            .any(|l| l.split_whitespace().any(|w| w == flag));
        assert_eq!(native_bf16(), listed, "native_bf16() against /proc/cpuinfo's `{flag}`");
    }
}
