//! QMIX's monotonic mixer (pymarl's `modules/mixers/qmix.py`): hypernetworks conditioned
//! on the state give non-negative weights, Q_tot = elu(q W1 + b1) w_final + V(s).

use crate::train::learn::nets::{share_linear, torch_linear};
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// A hypernetwork: Linear (state -> out), or Linear -> ReLU -> Linear with
/// `hypernet_layers = 2` (parameter names as pymarl's nn.Sequential: `0`, `2`).
#[derive(Debug)]
struct Hyper {
    first: nn::Linear,
    second: Option<nn::Linear>,
}

impl Hyper {
    fn forward(&self, x: &Tensor) -> Tensor {
        match &self.second {
            Some(second) => second.forward(&self.first.forward(x).relu()),
            None => self.first.forward(x),
        }
    }

    fn share(&self) -> Hyper {
        Hyper {
            first: share_linear(&self.first),
            second: self.second.as_ref().map(share_linear),
        }
    }
}

/// QMIX's monotonic mixer with hypernetworks conditioned on the state.
#[derive(Debug)]
pub struct QMixer {
    hyper_w1: Hyper,
    hyper_w_final: Hyper,
    hyper_b1: nn::Linear,
    v1: nn::Linear,
    v2: nn::Linear,
    n_agents: i64,
    embed: i64,
}

impl QMixer {
    pub fn new(
        p: &nn::Path,
        state_dim: i64,
        n_agents: i64,
        embed: i64,
        layers: u32,
        hyper_embed: i64,
        rng: &mut ChaCha8Rng,
    ) -> QMixer {
        let mut hyper = |name: &str, out: i64| {
            let q = p / name;
            if layers >= 2 {
                let first = torch_linear(&q / "0", state_dim, hyper_embed, rng);
                let second = torch_linear(&q / "2", hyper_embed, out, rng);
                Hyper {
                    first,
                    second: Some(second),
                }
            } else {
                Hyper {
                    first: torch_linear(&q / "0", state_dim, out, rng),
                    second: None,
                }
            }
        };
        let hyper_w1 = hyper("hyper_w_1", embed * n_agents);
        let hyper_w_final = hyper("hyper_w_final", embed);
        QMixer {
            hyper_w1,
            hyper_w_final,
            hyper_b1: torch_linear(p / "hyper_b_1", state_dim, embed, rng),
            v1: torch_linear(p / "V" / "0", state_dim, embed, rng),
            v2: torch_linear(p / "V" / "2", embed, 1, rng),
            n_agents,
            embed,
        }
    }

    /// The same mixer sharing this one's weights (movable to another thread).
    pub fn share(&self) -> QMixer {
        QMixer {
            hyper_w1: self.hyper_w1.share(),
            hyper_w_final: self.hyper_w_final.share(),
            hyper_b1: share_linear(&self.hyper_b1),
            v1: share_linear(&self.v1),
            v2: share_linear(&self.v2),
            n_agents: self.n_agents,
            embed: self.embed,
        }
    }

    /// The state-conditioned mixing weights, computed once per state and reused for any
    /// number of utility variants.
    pub fn weights(&self, states: &Tensor) -> MixWeights {
        let n = states.size()[0];
        let w1 = self
            .hyper_w1
            .forward(states)
            .abs()
            .view([n, self.n_agents, self.embed]);
        let b1 = self.hyper_b1.forward(states).view([n, 1, self.embed]);
        let w_final = self
            .hyper_w_final
            .forward(states)
            .abs()
            .view([n, self.embed, 1]);
        let v = self
            .v2
            .forward(&self.v1.forward(states).relu())
            .view([n, 1, 1]);
        MixWeights { w1, b1, w_final, v }
    }

    /// qs [N, K, n] (K variants of the agents' utilities sharing one state), states [N, S]
    /// -> Q_tot [N, K].
    pub fn forward(&self, qs: &Tensor, states: &Tensor) -> Tensor {
        self.weights(states).apply(qs)
    }
}

/// QMIX's per-state weights: Q_tot = elu(q W1 + b1) w_final + V.
#[derive(Debug)]
pub struct MixWeights {
    w1: Tensor,
    b1: Tensor,
    w_final: Tensor,
    v: Tensor,
}

impl MixWeights {
    /// w1 [N, n, E] (|W1|), b1 [N, 1, E], w_final [N, E, 1] (|w_final|), v [N, 1, 1].
    pub fn parts(&self) -> [&Tensor; 4] {
        [&self.w1, &self.b1, &self.w_final, &self.v]
    }

    pub fn from_parts([w1, b1, w_final, v]: [Tensor; 4]) -> MixWeights {
        MixWeights { w1, b1, w_final, v }
    }

    /// qs [N, K, n] -> [N, K]. One variant (the learner's plain joint value) is a
    /// broadcast product and a sum: libtorch runs a [N] batch of [1 x n] x [n x E]
    /// matmuls as N tiny GEMM calls, which made the mixer a large part of a QMIX step.
    pub fn apply(&self, qs: &Tensor) -> Tensor {
        let s = qs.size();
        let (nb, k) = (s[0], s[1]);
        if k == 1 {
            let embed = self.w1.size()[2];
            let hidden = ((qs.view([nb, -1, 1]) * &self.w1).sum_dim_intlist(
                [1i64].as_slice(),
                false,
                Kind::Float,
            ) + self.b1.view([nb, embed]))
            .elu();
            let out = (hidden * self.w_final.view([nb, embed])).sum_dim_intlist(
                [1i64].as_slice(),
                true,
                Kind::Float,
            ) + self.v.view([nb, 1]);
            return out;
        }
        let hidden = (qs.bmm(&self.w1) + &self.b1).elu();
        (hidden.bmm(&self.w_final) + &self.v).squeeze_dim(-1)
    }

    /// CGRPA's counterfactual baseline B_i = sum_a pi_i(a) f(q with q_i := Q_i(a), s)
    /// for all agents at once, the n x |A| variants batched through one `apply`.
    /// chosen [N, n], q_all and pi [N, n, A] -> [N, n]. The tensor reference for the
    /// fused kernel (`cgrpa_kernel`), and the path off the CPU.
    pub fn counterfactual_baseline(&self, chosen: &Tensor, q_all: &Tensor, pi: &Tensor) -> Tensor {
        let s = q_all.size();
        let (nb, n, na) = (s[0], s[1], s[2]);
        let eye = Tensor::eye(n, (Kind::Float, q_all.device()));
        let keep = eye.ones_like().g_sub(&eye).view([1, n, 1, n]);
        let put = eye.view([1, n, 1, n]);
        let variants = chosen.view([nb, 1, 1, n]) * keep + q_all.view([nb, n, na, 1]) * put;
        let f_cf = self
            .apply(&variants.reshape([nb, n * na, n]))
            .view([nb, n, na]);
        (pi * f_cf).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use tch::{Device, nn::VarStore};

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(0)
    }

    #[test]
    fn qmix_is_monotone_and_batches_variants() {
        tch::manual_seed(2);
        let vs = VarStore::new(Device::Cpu);
        let mixer = QMixer::new(&vs.root(), 6, 3, 8, 2, 16, &mut rng());
        let states = Tensor::randn([4, 6], (Kind::Float, Device::Cpu));
        let qs = Tensor::randn([4, 1, 3], (Kind::Float, Device::Cpu));
        let base = mixer.forward(&qs, &states);
        let bumped = mixer.forward(
            &(&qs + Tensor::from_slice(&[0.0f32, 0.5, 0.0]).view([1, 1, 3])),
            &states,
        );
        assert!(
            bool::try_from((bumped - &base).ge(0.0).all()).unwrap(),
            "dQtot/dQ_i >= 0"
        );
        // K variants at once equal K separate calls.
        let variants = Tensor::randn([4, 5, 3], (Kind::Float, Device::Cpu));
        let all = mixer.forward(&variants, &states);
        for k in 0..5 {
            let one = mixer.forward(&variants.narrow(1, k, 1), &states);
            let d = (one.squeeze_dim(1) - all.select(1, k))
                .abs()
                .max()
                .double_value(&[]);
            assert!(d < 1e-6);
        }
    }
}
