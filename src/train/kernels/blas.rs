//! libtorch's own BLAS sgemm (MKL in the torch wheel), found in the process at run time.
//!
//! On an AVX2-only CPU MKL runs the agent network's larger products faster than
//! matrixmultiply (`clmarl bench gemm` on an AMD EPYC: 0.76-0.92x its time from 96 rows
//! on). libtorch exports MKL's Fortran `sgemm_`; calling it on the kernels' slices keeps
//! the kernels free of tensors. A libtorch without the symbol (another BLAS build) leaves
//! `sgemm` answering false, and the caller keeps matrixmultiply.

use std::ffi::{c_char, c_int, c_void};
use std::sync::OnceLock;

/// Fortran BLAS `sgemm_` (column-major, LP64 integers).
type SgemmFn = unsafe extern "C" fn(
    transa: *const c_char,
    transb: *const c_char,
    m: *const c_int,
    n: *const c_int,
    k: *const c_int,
    alpha: *const f32,
    a: *const f32,
    lda: *const c_int,
    b: *const f32,
    ldb: *const c_int,
    beta: *const f32,
    c: *mut f32,
    ldc: *const c_int,
) -> ();

/// MKL's per-thread thread count (`MKL_Set_Num_Threads_Local`, the C entry point; the
/// lowercase `mkl_set_num_threads_local` libtorch exports is the Fortran one, taking a
/// pointer): set to 1 around a call so that a product on a learner thread never starts an
/// OpenMP team beside the other learner threads.
type SetThreadsLocalFn = unsafe extern "C" fn(c_int) -> c_int;

struct Blas {
    sgemm: SgemmFn,
    set_threads_local: Option<SetThreadsLocalFn>,
}

fn symbol(name: &std::ffi::CStr) -> Option<*mut c_void> {
    // SAFETY: dlsym with RTLD_DEFAULT only looks a name up in the libraries already loaded.
    let p = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
    (!p.is_null()).then_some(p)
}

fn blas() -> Option<&'static Blas> {
    static BLAS: OnceLock<Option<Blas>> = OnceLock::new();
    BLAS.get_or_init(|| {
        // libtorch_cpu is linked into every binary of this crate, so it is loaded by now.
        let sgemm = symbol(c"sgemm_")?;
        // SAFETY: `sgemm_` is the Fortran BLAS entry point, whose signature `SgemmFn` is;
        // `MKL_Set_Num_Threads_Local` is MKL's `int (int)`.
        Some(Blas {
            sgemm: unsafe { std::mem::transmute::<*mut c_void, SgemmFn>(sgemm) },
            set_threads_local: symbol(c"MKL_Set_Num_Threads_Local")
                .map(|p| unsafe { std::mem::transmute::<*mut c_void, SetThreadsLocalFn>(p) }),
        })
    })
    .as_ref()
}

/// Whether the process has a BLAS sgemm to hand products to (printed by `clmarl info`).
pub fn available() -> bool {
    blas().is_some()
}

/// A row-major operand [rows, cols] with strides (row, column) as BLAS sees it: in
/// column-major terms it is the transpose when its columns are contiguous. None when
/// neither stride is 1 or the leading dimension is too short for BLAS's rules.
fn as_column_major(rows: usize, cols: usize, (rs, cs): (usize, usize)) -> Option<(u8, usize)> {
    if cs == 1 && rs >= cols.max(1) {
        Some((b'N', rs)) // column-major [cols, rows]: the operand transposed
    } else if rs == 1 && cs >= rows.max(1) {
        Some((b'T', cs)) // column-major [rows, cols]: the operand itself
    } else {
        None
    }
}

/// C [m, n] = A [m, k] B [k, n] + beta C (row-major C with leading dimension `ldc`), by
/// BLAS on one thread; false (C untouched) when there is no BLAS or the strides are not
/// ones BLAS takes. Panics, as `gemm::gemm` does, unless every element the strides reach
/// lies inside its slice.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    sa: (usize, usize),
    b: &[f32],
    sb: (usize, usize),
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) -> bool {
    if !super::operands::check((m, k, n), a, sa, b, sb, c, ldc) {
        return true; // an empty product: nothing to do
    }
    let Some(blas) = blas() else { return false };
    // Row-major C = A B is column-major C^T = B^T A^T: B is BLAS's first operand.
    let (Some((tb, ldb)), Some((ta, lda))) = (as_column_major(k, n, sb), as_column_major(m, k, sa))
    else {
        return false;
    };
    let int = |v: usize| c_int::try_from(v).ok();
    let (Some(m), Some(n), Some(k), Some(lda), Some(ldb), Some(ldc)) =
        (int(m), int(n), int(k), int(lda), int(ldb), int(ldc.max(1)))
    else {
        return false;
    };
    let (tb, ta) = (tb as c_char, ta as c_char);
    let alpha = 1f32;
    // SAFETY: every element the strides reach lies inside the slices (`check`), the
    // leading dimensions satisfy BLAS's rules (`as_column_major`, ldc >= n), and C's rows
    // do not overlap.
    unsafe {
        let previous = blas.set_threads_local.map(|f| f(1));
        (blas.sgemm)(
            &tb,
            &ta,
            &n,
            &m,
            &k,
            &alpha,
            b.as_ptr(),
            &ldb,
            a.as_ptr(),
            &lda,
            &beta,
            c.as_mut_ptr(),
            &ldc,
        );
        if let (Some(f), Some(p)) = (blas.set_threads_local, previous) {
            f(p);
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn every_layout_equals_the_written_out_product() {
        if !available() {
            eprintln!("skipped: this libtorch exports no sgemm_");
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for &(m, k, n) in &[(1, 1, 1), (96, 64, 192), (130, 7, 33), (17, 300, 5)] {
            for a_transposed in [false, true] {
                for b_row_major in [true, false] {
                    for beta in [0.0f32, 0.5] {
                        let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                        let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                        let ldc = n + 2;
                        let c0: Vec<f32> =
                            (0..m * ldc).map(|_| rng.random_range(-1.0..1.0)).collect();
                        let sa = if a_transposed { (1, m) } else { (k, 1) };
                        let sb = if b_row_major { (n, 1) } else { (1, k) };
                        let mut c = c0.clone();
                        assert!(sgemm((m, k, n), &a, sa, &b, sb, beta, &mut c, ldc));
                        for i in 0..m {
                            for j in 0..ldc {
                                let want = if j < n {
                                    (0..k)
                                        .map(|p| {
                                            a[i * sa.0 + p * sa.1] as f64
                                                * b[p * sb.0 + j * sb.1] as f64
                                        })
                                        .sum::<f64>()
                                        + beta as f64 * c0[i * ldc + j] as f64
                                } else {
                                    c0[i * ldc + j] as f64 // padding past n untouched
                                };
                                let got = c[i * ldc + j] as f64;
                                assert!(
                                    (got - want).abs() < 1e-4 * (k as f64).sqrt().max(1.0),
                                    "{m}x{k}x{n} aT={a_transposed} bR={b_row_major} beta={beta} \
                                     at ({i}, {j}): {got} vs {want}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// A resumed run continues bit for bit only if a product's result does not depend on
    /// where its operands lie: MKL picks code paths by alignment.
    #[test]
    fn the_result_does_not_depend_on_alignment() {
        if !available() {
            eprintln!("skipped: this libtorch exports no sgemm_");
            return;
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        for &(m, k, n, a_transposed) in &[
            (96, 64, 192, false),
            (5760, 64, 192, false),
            (192, 576, 64, true),
            (64, 192, 64, false),
        ] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let sa = if a_transposed { (1, m) } else { (k, 1) };
            let mut first: Option<Vec<u32>> = None;
            for offset in 0..16 {
                let at: Vec<f32> = std::iter::repeat_n(0.0, offset)
                    .chain(a.iter().copied())
                    .collect();
                let bt: Vec<f32> = std::iter::repeat_n(0.0, 15 - offset)
                    .chain(b.iter().copied())
                    .collect();
                let mut c = vec![0f32; offset % 5 + m * n];
                let cs = offset % 5;
                assert!(sgemm(
                    (m, k, n),
                    &at[offset..],
                    sa,
                    &bt[15 - offset..],
                    (n, 1),
                    0.0,
                    &mut c[cs..],
                    n
                ));
                let bits: Vec<u32> = c[cs..].iter().map(|v| v.to_bits()).collect();
                match &first {
                    None => first = Some(bits),
                    Some(f) => assert!(
                        f == &bits,
                        "{m}x{k}x{n}: offset {offset} changed the result"
                    ),
                }
            }
        }
    }

    #[test]
    fn strides_blas_cannot_take_are_refused_and_c_kept() {
        // A with neither stride 1 (every other row and column of a larger matrix).
        let a = vec![1f32; 64];
        let b = vec![1f32; 16];
        let mut c = vec![7f32; 16];
        assert!(!sgemm((4, 4, 4), &a, (16, 2), &b, (4, 1), 0.0, &mut c, 4));
        assert_eq!(c, vec![7f32; 16]);
        // A leading dimension shorter than a row: BLAS would reject it.
        assert_eq!(as_column_major(3, 5, (4, 1)), None);
        assert_eq!(as_column_major(3, 5, (5, 1)), Some((b'N', 5)));
        assert_eq!(as_column_major(3, 5, (1, 3)), Some((b'T', 3)));
    }

    #[test]
    #[should_panic(expected = "A is too short")]
    fn operands_too_short_for_their_strides_panic_before_blas_reads_them() {
        let mut c = vec![0f32; 16];
        sgemm(
            (4, 4, 4),
            &[1.0; 15],
            (4, 1),
            &[1.0; 16],
            (4, 1),
            0.0,
            &mut c,
            4,
        );
    }
}
