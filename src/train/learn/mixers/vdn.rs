//! VDN (pymarl's `modules/mixers/vdn.py`): the joint value is the sum of the agents'.

use tch::{Kind, Tensor};

/// qs [.., n] -> [..]: the sum over agents.
pub fn mix(qs: &Tensor) -> Tensor {
    qs.sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
}

/// B_i = sum_a pi_i(a) f(q with q_i := Q_i(a)) for f a sum: sum_j q_j + E_pi[Q_i] - q_i.
/// chosen [N, n], q_all and pi [N, n, A] -> [N, n].
pub fn counterfactual_baseline(chosen: &Tensor, q_all: &Tensor, pi: &Tensor) -> Tensor {
    let sum =
        |t: &Tensor, dim: i64, keep: bool| t.sum_dim_intlist([dim].as_slice(), keep, Kind::Float);
    sum(chosen, -1, true) + sum(&(pi * q_all), -1, false) - chosen
}
