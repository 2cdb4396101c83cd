//! The mixers, one module each as pymarl's `modules/mixers/`, chosen by name in one place
//! (`build`): `qmix` and `vdn` mix the agents' utilities into Q_tot; IQL has no mixer
//! (`build` gives none, and the learner trains each agent on its own utility).

pub mod qmix;
pub mod vdn;

pub use qmix::{MixWeights, QMixer};

use crate::train::config::MixerKind;
use rand_chacha::ChaCha8Rng;
use tch::Tensor;
use tch::nn;

/// The sizes a mixer is built with (the config's `mixing_embed_dim`, `hypernet_layers`
/// and `hypernet_embed`, and the map's state and team).
#[derive(Debug, Clone, Copy)]
pub struct MixerShape {
    pub state_dim: i64,
    pub n_agents: i64,
    pub embed: i64,
    pub hypernet_layers: u32,
    pub hypernet_embed: i64,
}

/// The mixer `kind` names, its parameters under `p`; None for IQL.
pub fn build(
    kind: MixerKind,
    p: &nn::Path,
    shape: MixerShape,
    rng: &mut ChaCha8Rng,
) -> Option<Mixer> {
    match kind {
        MixerKind::Qmix => Some(Mixer::Qmix(QMixer::new(
            p,
            shape.state_dim,
            shape.n_agents,
            shape.embed,
            shape.hypernet_layers,
            shape.hypernet_embed,
            rng,
        ))),
        MixerKind::Vdn => Some(Mixer::Vdn),
        MixerKind::None => None,
    }
}

/// A mixer with its per-state part evaluated: apply it to utility variants.
pub enum Mixing {
    Qmix(MixWeights),
    Vdn,
}

impl Mixing {
    pub fn apply(&self, qs: &Tensor) -> Tensor {
        match self {
            Mixing::Qmix(w) => w.apply(qs),
            Mixing::Vdn => vdn::mix(qs),
        }
    }

    /// B_i = sum_a pi_i(a) f(q with q_i := Q_i(a)): chosen [N, n], q_all and pi
    /// [N, n, A] -> [N, n]. VDN's f is a sum, so B_i = sum_j q_j + E_pi[Q_i] - q_i.
    pub fn counterfactual_baseline(&self, chosen: &Tensor, q_all: &Tensor, pi: &Tensor) -> Tensor {
        match self {
            Mixing::Qmix(w) => w.counterfactual_baseline(chosen, q_all, pi),
            Mixing::Vdn => vdn::counterfactual_baseline(chosen, q_all, pi),
        }
    }
}

/// A mixer: QMIX's hypernetworks, or VDN's sum (no parameters).
#[derive(Debug)]
pub enum Mixer {
    Qmix(QMixer),
    Vdn,
}

impl Mixer {
    /// The same mixer sharing this one's weights (movable to another thread).
    pub fn share(&self) -> Mixer {
        match self {
            Mixer::Qmix(m) => Mixer::Qmix(m.share()),
            Mixer::Vdn => Mixer::Vdn,
        }
    }

    /// Evaluate the state-conditioned part once (QMIX's hypernetworks).
    pub fn mixing(&self, states: &Tensor) -> Mixing {
        match self {
            Mixer::Qmix(m) => Mixing::Qmix(m.weights(states)),
            Mixer::Vdn => Mixing::Vdn,
        }
    }

    /// qs [N, K, n], states [N, S] -> [N, K].
    pub fn forward(&self, qs: &Tensor, states: &Tensor) -> Tensor {
        match self {
            Mixer::Qmix(m) => m.forward(qs, states),
            Mixer::Vdn => vdn::mix(qs),
        }
    }
}
