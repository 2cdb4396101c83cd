//! The fused CPU kernels: forward and backward passes on plain slices, chosen by CPU
//! feature at run time. No tensors; `learn` wraps them behind the same functions its
//! libtorch path uses, and the tests check them against libtorch's autograd.

pub mod agent;
pub mod blas;
pub mod cgrpa;
pub mod fastmath;
pub mod gemm;
pub mod operands;
pub mod peak;
pub mod simd;
