//! The bounds check of a strided matrix product, made before any GEMM route (the direct
//! kernels, matrixmultiply, BLAS) reads its operands through raw pointers: one rule, so
//! that every route panics the same way on a short slice.

/// Panics unless every element the strides reach lies inside its slice and C's rows do
/// not overlap; false when the product is empty (nothing to do).
pub fn check(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    c: &[f32],
    ldc: usize,
) -> bool {
    if m == 0 || n == 0 {
        return false;
    }
    let last = |rs: usize, cs: usize, rows: usize, cols: usize| {
        (rows.max(1) - 1) * rs + (cols.max(1) - 1) * cs + 1
    };
    if k > 0 {
        assert!(a.len() >= last(rsa, csa, m, k), "gemm: A is too short");
        assert!(b.len() >= last(rsb, csb, k, n), "gemm: B is too short");
    }
    assert!(c.len() >= last(ldc, 1, m, n), "gemm: C is too short");
    assert!(ldc >= n, "gemm: C's rows overlap");
    true
}
