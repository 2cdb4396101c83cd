//! C = A B + beta C on row-major slices: the one matrix product the fused kernels use.
//!
//! QMIX's recurrent products are small (a few dozen to a few hundred rows times a 64 x 192
//! weight) and come once per time step. A general sgemm (matrixmultiply's) copies both
//! operands into packed panels on every call, which at these sizes costs as much as the
//! arithmetic, and its widest kernel is AVX2's 8 x 8. Where B is row-major (its columns
//! contiguous, which the callers arrange by keeping transposed weights), this module runs
//! a register-blocked kernel straight on the operands: on AVX-512, 4 rows of A against up
//! to 96 columns of B (24 accumulators of 16 lanes); on AVX2, 4 rows against 24 columns
//! (12 accumulators of 8 lanes); the last vector masked so that any width works.
//! On AVX2 the larger products go to libtorch's BLAS (MKL, `kernels::blas`), which runs
//! them faster than matrixmultiply there; everything else goes to matrixmultiply.

use super::operands::check;

/// Deepest product the direct kernel takes. Deeper ones (the weight gradients, summed
/// over every row of a batch) stream B through the cache once per 4 rows of A, and there
/// matrixmultiply's packed blocking is faster (`clmarl bench gemm`: 0.9x at depth 5,760).
const DIRECT_MAX_DEPTH: usize = 512;

/// Most rows the AVX2 direct kernel takes (see `gemm`).
const AVX2_DIRECT_MAX_ROWS: usize = 16;

/// On AVX2, the products of more rows than the direct kernel takes go to BLAS if they have
/// at least this many columns: MKL takes 0.87x matrixmultiply's time at 48 rows and
/// 0.8x from 96 on, but 2.8x on the 9-column output layer (`clmarl bench gemm` on an AMD
/// EPYC).
const AVX2_BLAS_MIN_COLS: usize = 16;

/// Which GEMMs `gemm` may use besides matrixmultiply: `CLMARL_GEMM` lets a benchmark or
/// a test time each with one binary.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Choice {
    /// The direct kernels and, on AVX2, libtorch's BLAS (unset: the default).
    All,
    /// The direct kernels, no BLAS (`CLMARL_GEMM=no-blas`).
    NoBlas,
    /// matrixmultiply alone (`CLMARL_GEMM=matrixmultiply`).
    Matrixmultiply,
}

fn choice() -> Choice {
    static CHOICE: std::sync::OnceLock<Choice> = std::sync::OnceLock::new();
    *CHOICE.get_or_init(|| match std::env::var("CLMARL_GEMM").as_deref() {
        Err(_) | Ok("") => Choice::All,
        Ok("no-blas") => Choice::NoBlas,
        Ok("matrixmultiply") => Choice::Matrixmultiply,
        Ok(other) => {
            log::warn!(
                "CLMARL_GEMM={other} is not one of no-blas, matrixmultiply: using every GEMM"
            );
            Choice::All
        }
    })
}

/// Which direct kernel runs: the kernels' path (`train::kernels::simd`: AVX-512 or AVX2),
/// unless `CLMARL_GEMM=matrixmultiply`.
#[cfg(target_arch = "x86_64")]
fn direct_kernel() -> Option<crate::train::kernels::simd::Simd> {
    use crate::train::kernels::simd::{self, Simd};
    match simd::active() {
        s @ (Simd::Avx512 | Simd::Avx2) if choice() != Choice::Matrixmultiply => Some(s),
        _ => None,
    }
}

/// Whether `gemm` hands an AVX2 product of this shape to libtorch's BLAS.
#[cfg(target_arch = "x86_64")]
fn avx2_blas_takes(m: usize, n: usize) -> bool {
    choice() == Choice::All && m > AVX2_DIRECT_MAX_ROWS && n >= AVX2_BLAS_MIN_COLS
}

/// Which GEMMs `gemm` uses on the path `simd`, in words (`clmarl info`, `bench learner`).
pub fn routes(simd: crate::train::kernels::simd::Simd) -> String {
    use crate::train::kernels::simd::Simd;
    let choice = choice();
    let direct = match simd {
        _ if choice == Choice::Matrixmultiply => None,
        Simd::Avx512 => Some(format!(
            "the direct avx512 kernel up to depth {DIRECT_MAX_DEPTH}"
        )),
        Simd::Avx2 => Some(format!(
            "the direct avx2 kernel up to {AVX2_DIRECT_MAX_ROWS} rows"
        )),
        Simd::Portable => None,
    };
    let blas = (simd == Simd::Avx2 && choice == Choice::All).then(|| {
        if super::blas::available() {
            format!("libtorch's BLAS above that with {AVX2_BLAS_MIN_COLS}+ columns")
        } else {
            "no BLAS (this libtorch exports no sgemm_)".to_string()
        }
    });
    let mut parts: Vec<String> = direct.into_iter().chain(blas).collect();
    parts.push(
        if parts.is_empty() {
            "matrixmultiply for every product"
        } else {
            "matrixmultiply otherwise"
        }
        .to_string(),
    );
    let switch = match choice {
        Choice::All => "",
        Choice::NoBlas => " (CLMARL_GEMM=no-blas)",
        Choice::Matrixmultiply => " (CLMARL_GEMM=matrixmultiply)",
    };
    format!("{}{switch}", parts.join(", "))
}

/// C [m, n] = A [m, k] B [k, n] + beta C, with A and B given by (row, column) strides and
/// C row-major with leading dimension `ldc`. Checked: every element the strides reach lies
/// inside its slice.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) {
    if !check((m, k, n), a, (rsa, csa), b, (rsb, csb), c, ldc) {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if csb == 1 && (1..=DIRECT_MAX_DEPTH).contains(&k) {
        use crate::train::kernels::simd::Simd;
        match direct_kernel() {
            Some(Simd::Avx512) => {
                // SAFETY: the CPU has AVX-512F (`simd::active`), and the bounds were
                // checked above.
                unsafe { avx512::gemm((m, k, n), a, (rsa, csa), b, rsb, beta, c, ldc) };
                return;
            }
            // On AVX2 only where matrixmultiply's packing outweighs its better blocking:
            // the actor's few rows per step (`clmarl bench gemm`/`bench learner` with
            // CLMARL_SIMD=avx2: acting 3x faster; from 48 rows on, matrixmultiply wins).
            Some(Simd::Avx2) if m <= AVX2_DIRECT_MAX_ROWS => {
                // SAFETY: the CPU has AVX2 and FMA, and the bounds were checked above.
                unsafe { avx2::gemm((m, k, n), a, (rsa, csa), b, rsb, beta, c, ldc) };
                return;
            }
            _ => {}
        }
    }
    #[cfg(target_arch = "x86_64")]
    if direct_kernel() == Some(crate::train::kernels::simd::Simd::Avx2)
        && avx2_blas_takes(m, n)
        && super::blas::sgemm((m, k, n), a, (rsa, csa), b, (rsb, csb), beta, c, ldc)
    {
        return;
    }
    packed_sgemm((m, k, n), a, (rsa, csa), b, (rsb, csb), beta, c, ldc);
}

/// The matrixmultiply path alone (the reference the tests and benchmarks compare with).
#[allow(clippy::too_many_arguments)]
pub fn gemm_reference(
    dims: (usize, usize, usize),
    a: &[f32],
    sa: (usize, usize),
    b: &[f32],
    sb: (usize, usize),
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) {
    if check(dims, a, sa, b, sb, c, ldc) {
        packed_sgemm(dims, a, sa, b, sb, beta, c, ldc);
    }
}

/// matrixmultiply's packed sgemm on operands `check` has accepted.
#[allow(clippy::too_many_arguments)]
fn packed_sgemm(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
    ldc: usize,
) {
    // SAFETY: every element the strides reach lies inside the slices (`check`), and C's
    // rows of length n do not overlap (ldc >= n).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            ldc as isize,
            1,
        );
    }
}

/// `B^T` of a row-major [rows, cols] matrix, row-major [cols, rows]: how a layer's weight
/// [out, in] becomes the row-major right operand of `x W^T`.
pub fn transpose(w: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    assert_eq!(w.len(), rows * cols, "transpose: not [rows, cols]");
    let mut t = vec![0f32; rows * cols];
    for (r, row) in w.chunks_exact(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            t[c * rows + r] = v;
        }
    }
    t
}

/// One micro-tile of a direct kernel: up to `MR` rows of C from `a`, `cols` columns from
/// `b`, over a pass of `kc` of the depth.
#[cfg(target_arch = "x86_64")]
struct Tile {
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    kc: usize,
    cols: usize,
    beta: f32,
}

/// Depth of one pass over B in the direct kernels, so that a panel of B stays in L1/L2
/// across row tiles.
#[cfg(target_arch = "x86_64")]
const KC: usize = 256;

/// The direct kernels' blocking, shared by both widths: passes of `KC` over the depth,
/// tiles of `mr` rows by `nc` columns; `tile(t, rows)` computes one.
///
/// # Safety
/// Every element the strides reach lies inside the slices (B row-major with leading
/// dimension `ldb`), and `tile` may be called on the CPU at hand.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
#[inline(always)]
unsafe fn blocked(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    ldb: usize,
    beta: f32,
    c: &mut [f32],
    ldc: usize,
    (mr, nc): (usize, usize),
    tile: impl Fn(&Tile, usize),
) {
    let (a, b, c) = (a.as_ptr(), b.as_ptr(), c.as_mut_ptr());
    let mut p0 = 0;
    while p0 < k {
        let kc = KC.min(k - p0);
        // Only the first pass over k sees the caller's beta; later ones accumulate.
        let beta = if p0 == 0 { beta } else { 1.0 };
        let mut j0 = 0;
        while j0 < n {
            let cols = nc.min(n - j0);
            let mut i0 = 0;
            while i0 < m {
                let t = Tile {
                    // SAFETY: inside the slices (the caller's guarantee).
                    a: unsafe { a.add(i0 * rsa + p0 * csa) },
                    rsa,
                    csa,
                    // SAFETY: as above.
                    b: unsafe { b.add(p0 * ldb + j0) },
                    ldb,
                    // SAFETY: as above.
                    c: unsafe { c.add(i0 * ldc + j0) },
                    ldc,
                    kc,
                    cols,
                    beta,
                };
                tile(&t, mr.min(m - i0));
                i0 += mr;
            }
            j0 += nc;
        }
        p0 += kc;
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Tile;
    use std::arch::x86_64::*;

    /// Rows of A per micro-tile.
    const MR: usize = 4;
    /// 16-lane vectors of B's columns per micro-tile (96 columns).
    const NV: usize = 6;

    /// See `super::gemm`; B is row-major with leading dimension `ldb`.
    ///
    /// # Safety
    /// The CPU has AVX-512F, and every element the strides reach lies inside the slices.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemm(
        dims: (usize, usize, usize),
        a: &[f32],
        sa: (usize, usize),
        b: &[f32],
        ldb: usize,
        beta: f32,
        c: &mut [f32],
        ldc: usize,
    ) {
        // SAFETY: the caller's guarantees; `tile` runs on this AVX-512 CPU.
        unsafe {
            super::blocked(
                dims,
                a,
                sa,
                b,
                ldb,
                beta,
                c,
                ldc,
                (MR, 16 * NV),
                |t, rows| tile(t, rows),
            )
        }
    }

    /// Dispatches to a kernel with the tile's row and vector counts as constants, so
    /// that the accumulators live in registers.
    #[target_feature(enable = "avx512f")]
    fn tile(t: &Tile, rows: usize) {
        let vecs = t.cols.div_ceil(16);
        macro_rules! by_vecs {
            ($r:literal) => {
                // SAFETY: the tile lies inside the operands (`super::blocked`).
                match vecs {
                    1 => unsafe { kernel::<$r, 1>(t) },
                    2 => unsafe { kernel::<$r, 2>(t) },
                    3 => unsafe { kernel::<$r, 3>(t) },
                    4 => unsafe { kernel::<$r, 4>(t) },
                    5 => unsafe { kernel::<$r, 5>(t) },
                    _ => unsafe { kernel::<$r, 6>(t) },
                }
            };
        }
        match rows {
            1 => by_vecs!(1),
            2 => by_vecs!(2),
            3 => by_vecs!(3),
            _ => by_vecs!(4),
        }
    }

    /// # Safety
    /// `R` rows and `t.cols` columns of the tile lie inside the operands.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn kernel<const R: usize, const V: usize>(t: &Tile) {
        // The last vector covers the columns left over (all 16 when they fill it).
        let tail = t.cols - 16 * (V - 1);
        let last_mask: __mmask16 = if tail >= 16 {
            0xFFFF
        } else {
            ((1u32 << tail) - 1) as __mmask16
        };
        let mut acc = [[_mm512_setzero_ps(); V]; R];
        let mut bv = [_mm512_setzero_ps(); V];
        for p in 0..t.kc {
            let brow = unsafe { t.b.add(p * t.ldb) };
            for (v, slot) in bv.iter_mut().enumerate() {
                *slot = if v + 1 == V {
                    unsafe { _mm512_maskz_loadu_ps(last_mask, brow.add(16 * v)) }
                } else {
                    unsafe { _mm512_loadu_ps(brow.add(16 * v)) }
                };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(unsafe { *t.a.add(r * t.rsa + p * t.csa) });
                for (slot, &bvec) in row.iter_mut().zip(&bv) {
                    *slot = _mm512_fmadd_ps(av, bvec, *slot);
                }
            }
        }
        let beta = _mm512_set1_ps(t.beta);
        for (r, row) in acc.iter().enumerate() {
            let crow = unsafe { t.c.add(r * t.ldc) };
            for (v, &sum) in row.iter().enumerate() {
                let mask = if v + 1 == V { last_mask } else { 0xFFFF };
                let dst = unsafe { crow.add(16 * v) };
                let out = if t.beta == 0.0 {
                    sum
                } else if t.beta == 1.0 {
                    _mm512_add_ps(sum, unsafe { _mm512_maskz_loadu_ps(mask, dst) })
                } else {
                    _mm512_fmadd_ps(beta, unsafe { _mm512_maskz_loadu_ps(mask, dst) }, sum)
                };
                unsafe { _mm512_mask_storeu_ps(dst, mask, out) };
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Tile;
    use std::arch::x86_64::*;

    /// Rows of A per micro-tile.
    const MR: usize = 4;
    /// 8-lane vectors of B's columns per micro-tile (24 columns): 12 accumulators, 3 of
    /// B and a broadcast fill AVX2's 16 registers.
    const NV: usize = 3;

    /// Lanes below `n` set (AVX2's masked loads and stores take a vector of lanes).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn lanes_below(n: usize) -> __m256i {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(n as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }

    /// See `super::gemm`; B is row-major with leading dimension `ldb`.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA, and every element the strides reach lies inside the
    /// slices.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gemm(
        dims: (usize, usize, usize),
        a: &[f32],
        sa: (usize, usize),
        b: &[f32],
        ldb: usize,
        beta: f32,
        c: &mut [f32],
        ldc: usize,
    ) {
        // SAFETY: the caller's guarantees; `tile` runs on this AVX2 CPU.
        unsafe {
            super::blocked(
                dims,
                a,
                sa,
                b,
                ldb,
                beta,
                c,
                ldc,
                (MR, 8 * NV),
                |t, rows| tile(t, rows),
            )
        }
    }

    /// Dispatches to a kernel with the tile's row and vector counts as constants, so
    /// that the accumulators live in registers.
    #[target_feature(enable = "avx2,fma")]
    fn tile(t: &Tile, rows: usize) {
        let vecs = t.cols.div_ceil(8);
        macro_rules! by_vecs {
            ($r:literal) => {
                // SAFETY: the tile lies inside the operands (`super::blocked`).
                match vecs {
                    1 => unsafe { kernel::<$r, 1>(t) },
                    2 => unsafe { kernel::<$r, 2>(t) },
                    _ => unsafe { kernel::<$r, 3>(t) },
                }
            };
        }
        match rows {
            1 => by_vecs!(1),
            2 => by_vecs!(2),
            3 => by_vecs!(3),
            _ => by_vecs!(4),
        }
    }

    /// # Safety
    /// `R` rows and `t.cols` columns of the tile lie inside the operands.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn kernel<const R: usize, const V: usize>(t: &Tile) {
        // The last vector covers the columns left over (all 8 when they fill it).
        let tail = t.cols - 8 * (V - 1);
        let last = lanes_below(tail);
        let all = lanes_below(8);
        let mut acc = [[_mm256_setzero_ps(); V]; R];
        let mut bv = [_mm256_setzero_ps(); V];
        for p in 0..t.kc {
            let brow = unsafe { t.b.add(p * t.ldb) };
            for (v, slot) in bv.iter_mut().enumerate() {
                *slot = if v + 1 == V && tail < 8 {
                    unsafe { _mm256_maskload_ps(brow.add(8 * v), last) }
                } else {
                    unsafe { _mm256_loadu_ps(brow.add(8 * v)) }
                };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm256_set1_ps(unsafe { *t.a.add(r * t.rsa + p * t.csa) });
                for (slot, &bvec) in row.iter_mut().zip(&bv) {
                    *slot = _mm256_fmadd_ps(av, bvec, *slot);
                }
            }
        }
        let beta = _mm256_set1_ps(t.beta);
        for (r, row) in acc.iter().enumerate() {
            let crow = unsafe { t.c.add(r * t.ldc) };
            for (v, &sum) in row.iter().enumerate() {
                let mask = if v + 1 == V { last } else { all };
                let dst = unsafe { crow.add(8 * v) };
                let out = if t.beta == 0.0 {
                    sum
                } else if t.beta == 1.0 {
                    _mm256_add_ps(sum, unsafe { _mm256_maskload_ps(dst, mask) })
                } else {
                    _mm256_fmadd_ps(beta, unsafe { _mm256_maskload_ps(dst, mask) }, sum)
                };
                unsafe { _mm256_maskstore_ps(dst, mask, out) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(len: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-1.0..1.0)).collect()
    }

    /// C = A B + beta C written out in f64.
    #[allow(clippy::too_many_arguments)]
    fn slow(
        (m, k, n): (usize, usize, usize),
        a: &[f32],
        (rsa, csa): (usize, usize),
        b: &[f32],
        (rsb, csb): (usize, usize),
        beta: f32,
        c: &[f32],
        ldc: usize,
    ) -> Vec<f64> {
        let mut out: Vec<f64> = c.iter().map(|&v| v as f64).collect();
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k)
                    .map(|p| a[i * rsa + p * csa] as f64 * b[p * rsb + j * csb] as f64)
                    .sum();
                out[i * ldc + j] = s + beta as f64 * c[i * ldc + j] as f64;
            }
        }
        out
    }

    #[test]
    fn every_shape_and_layout_equals_the_written_out_product() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        // Rows and columns around the tile edges (4 rows, 16-lane vectors, 96 columns),
        // depths around the 256 pass, transposed and strided A, row- and column-major B;
        // on AVX2 the products of 17+ rows and 16+ columns are BLAS's.
        for &(m, k, n) in &[
            (1, 1, 1),
            (3, 5, 7),
            (4, 64, 192),
            (7, 64, 193),
            (9, 300, 17),
            (96, 64, 192),
            (70, 600, 16),
            (5, 513, 64),
            (13, 31, 96),
        ] {
            for a_transposed in [false, true] {
                for b_row_major in [true, false] {
                    for beta in [0.0f32, 1.0, 0.5] {
                        let a = random(m * k, &mut rng);
                        let b = random(k * n, &mut rng);
                        let ldc = n + 3;
                        let c0 = random(m * ldc, &mut rng);
                        let sa = if a_transposed { (1, m) } else { (k, 1) };
                        let sb = if b_row_major { (n, 1) } else { (1, k) };
                        let want = slow((m, k, n), &a, sa, &b, sb, beta, &c0, ldc);
                        for path in crate::train::kernels::simd::available() {
                            let mut c = c0.clone();
                            crate::train::kernels::simd::with(path, || {
                                gemm((m, k, n), &a, sa, &b, sb, beta, &mut c, ldc)
                            });
                            for (i, (g, w)) in c.iter().zip(&want).enumerate() {
                                // Padding columns of C (past n) must be left as they were.
                                let tol = 1e-4 * (k as f64).sqrt().max(1.0);
                                assert!(
                                    (*g as f64 - w).abs() < tol,
                                    "{path}: {m}x{k}x{n} aT={a_transposed} bR={b_row_major} \
                                     beta={beta} at {i}: {g} vs {w}"
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn transpose_swaps_rows_and_columns() {
        let w = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // [2, 3]
        assert_eq!(transpose(&w, 2, 3), vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
    }

    #[test]
    fn an_empty_depth_scales_c_by_beta() {
        // k = 0: C = beta C (the matrixmultiply path; the kernel needs k > 0).
        let mut c = vec![2.0f32; 6];
        gemm((2, 0, 3), &[], (0, 1), &[], (3, 1), 0.5, &mut c, 3);
        assert_eq!(c, vec![1.0; 6]);
    }
}
