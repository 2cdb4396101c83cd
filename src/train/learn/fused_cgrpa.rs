//! CGRPA's paper terms through the fused kernel (`cgrpa_kernel`), joined to libtorch's
//! autograd by cuts.
//!
//! A cut replaces a tensor of the graph (the utilities, the mixer's per-state weights)
//! by a detached leaf that the kernel's outputs and the rest of the loss are built on.
//! The kernel's outputs (A, KL, log pi) enter the loss as leaves too. After the loss's
//! backward, `CgrpaTrace::backward` turns their gradients into the inputs' gradients
//! (the kernel's backward pass), adds those to what reached the cut leaves directly, and
//! carries the sum on into the graph above the cuts with one more backward pass (of the
//! linear surrogate sum <original, gradient>), so every parameter gets exactly the
//! gradient the composed ops would have given it.

use crate::train::config::cgrpa::CgrpaConfig;
use crate::train::kernels;
use crate::train::kernels::cgrpa::{CgForward, CgInputs, CgOutputGrads, CgSettings, CgShape};
use crate::train::learn::cgrpa::CgrpaTerms;
use crate::train::learn::mixers::MixWeights;
use crate::train::learn::nets::{HostValues, tensor_data};
use tch::{Kind, Tensor};

/// A detached stand-in for `original` that collects the gradient meant for it.
pub struct Cut {
    original: Tensor,
    pub leaf: Tensor,
}

impl Cut {
    pub fn new(t: &Tensor) -> Cut {
        Cut {
            original: t.shallow_clone(),
            leaf: t.detach().set_requires_grad(t.requires_grad()),
        }
    }

    /// <original, leaf's gradient + extra>, whose backward hands that gradient on to
    /// the graph that made the original; None when there is nothing to hand on.
    fn carry(&self, extra: Tensor) -> Option<Tensor> {
        if !self.original.requires_grad() {
            return None;
        }
        let g = self.leaf.grad();
        let total = if g.defined() { g + extra } else { extra };
        Some((&self.original * total).sum(Kind::Float))
    }
}

/// The kernel's inputs, held for the backward pass: the tensors' own memory where they
/// are f32 CPU tensors (the activations and batch tensors are not written in place), so
/// no copy of the utilities or the mixer's weights is made.
struct CgHost {
    q: HostValues,
    logits: Option<HostValues>,
    avail: HostValues,
    chosen: Vec<i64>,
    w1: HostValues,
    b1: HostValues,
    wf: HostValues,
    v: HostValues,
}

impl CgHost {
    fn of(weights: &MixWeights, at: Scores, avail: &Tensor, chosen: &Tensor) -> CgHost {
        let [w1, b1, wf, v] = weights.parts().map(|p| HostValues::of(&p.detach()));
        CgHost {
            q: HostValues::of(&at.q_all.detach()),
            logits: at.logits.map(|l| HostValues::of(&l.detach())),
            avail: HostValues::of(avail),
            chosen: Vec::try_from(chosen.contiguous().view([-1])).expect("i64 actions"),
            w1,
            b1,
            wf,
            v,
        }
    }

    fn inputs(&self) -> CgInputs<'_> {
        CgInputs {
            q: self.q.as_slice(),
            logits: self.logits.as_ref().map(HostValues::as_slice),
            avail: self.avail.as_slice(),
            chosen: &self.chosen,
            w1: self.w1.as_slice(),
            b1: self.b1.as_slice(),
            wf: self.wf.as_slice(),
            v: self.v.as_slice(),
        }
    }
}

fn shape_of(weights: &MixWeights, q_all: &Tensor) -> CgShape {
    let s = q_all.size();
    CgShape {
        rows: s[0] as usize,
        agents: s[1] as usize,
        actions: s[2] as usize,
        embed: weights.parts()[0].size()[2] as usize,
    }
}

fn settings(cfg: &CgrpaConfig) -> CgSettings {
    CgSettings {
        temperature: cfg.temperature as f32,
        alpha: cfg.alpha as f32,
        kl_epsilon: cfg.kl_epsilon as f32,
        available_group: cfg.group_policy == crate::train::config::cgrpa::GroupPolicy::Available,
    }
}

/// The online side: CGRPA's terms with their gradients, the chosen utilities [N, n]
/// and the mixer's weights to mix with (both built on the cuts), and the trace.
pub struct OnlineTerms {
    pub terms: CgrpaTerms,
    pub chosen: Tensor,
    pub weights: MixWeights,
    pub trace: CgrpaTrace,
}

/// The utilities [N, n, A], and a policy network's logits [N, n, A] where pi_i is one
/// (`cgrpa.policy = "network"`; else pi_i is the softmax of the utilities).
#[derive(Clone, Copy)]
pub struct Scores<'a> {
    pub q_all: &'a Tensor,
    pub logits: Option<&'a Tensor>,
}

/// Shapes: weights for N states, avail [N, n, A], actions [N, n].
pub fn online(
    cfg: &CgrpaConfig,
    weights: &MixWeights,
    at: Scores,
    avail: &Tensor,
    actions: &Tensor,
) -> OnlineTerms {
    let q_all = at.q_all;
    let shape = shape_of(weights, q_all);
    let set = settings(cfg);
    let q = Cut::new(q_all);
    let logits = at.logits.map(Cut::new);
    let w = weights.parts().map(Cut::new);
    let data = CgHost::of(weights, at, avail, actions);
    let fwd = kernels::cgrpa::forward(shape, set, &data.inputs());
    let (nb, n, na) = (shape.rows as i64, shape.agents as i64, shape.actions as i64);
    let leaf = |v: &[f32], dims: &[i64]| Tensor::from_slice(v).view(dims).set_requires_grad(true);
    let advantage = leaf(&fwd.advantage, &[nb, n]);
    let kl = leaf(&fwd.kl, &[nb, n]);
    // log pi reaches the loss only through the policy-gradient term (KL is the
    // kernel's own output): without that term no leaf, no copy of [N, n, A].
    let log_pi = (cfg.pg_coef != 0.0).then(|| leaf(&fwd.log_pi, &[nb, n, na]));
    let chosen = q
        .leaf
        .gather(2, &actions.unsqueeze(2), false)
        .squeeze_dim(2);
    let terms = CgrpaTerms {
        advantage: advantage.shallow_clone(),
        kl: kl.shallow_clone(),
        log_pi: log_pi.as_ref().map(Tensor::shallow_clone),
        alive: avail.select(2, 1),
    };
    let leaves = MixWeights::from_parts(w.each_ref().map(|c| c.leaf.shallow_clone()));
    OnlineTerms {
        terms,
        chosen,
        weights: leaves,
        trace: CgrpaTrace {
            q,
            logits,
            w,
            outputs: (advantage, kl, log_pi),
            data,
            fwd,
            shape,
            set,
        },
    }
}

/// The target side: A_i [N, n] (no gradients) for the utilities at `chosen` [N, n].
pub fn target_advantage(
    cfg: &CgrpaConfig,
    weights: &MixWeights,
    at: Scores,
    avail: &Tensor,
    chosen: &Tensor,
) -> Tensor {
    let shape = shape_of(weights, at.q_all);
    let data = CgHost::of(weights, at, avail, chosen);
    let fwd = kernels::cgrpa::forward_values(shape, settings(cfg), &data.inputs());
    Tensor::from_slice(&fwd.advantage).view([shape.rows as i64, shape.agents as i64])
}

/// What the online side's backward needs.
pub struct CgrpaTrace {
    q: Cut,
    /// The policy network's logits, where pi_i is one.
    logits: Option<Cut>,
    w: [Cut; 4],
    /// Leaves: A, KL, log pi (when the loss has a policy-gradient term).
    outputs: (Tensor, Tensor, Option<Tensor>),
    data: CgHost,
    fwd: CgForward,
    shape: CgShape,
    set: CgSettings,
}

impl CgrpaTrace {
    /// Once the loss's backward has run: the kernel's backward, then the gradients of
    /// the cut tensors on into the agent network and the hypernetworks.
    pub fn backward(&self) {
        let grad = |t: &Tensor| -> Option<Vec<f32>> {
            let g = t.grad();
            g.defined().then(|| tensor_data(&g))
        };
        let cells = self.shape.rows * self.shape.agents;
        let (adv, kl, log_pi) = &self.outputs;
        let g_adv = grad(adv).unwrap_or_else(|| vec![0.0; cells]);
        let g_kl = grad(kl).unwrap_or_else(|| vec![0.0; cells]);
        let g_lp = log_pi.as_ref().and_then(grad);
        let g = kernels::cgrpa::backward(
            self.shape,
            self.set,
            &self.data.inputs(),
            &self.fwd,
            &CgOutputGrads {
                advantage: &g_adv,
                kl: &g_kl,
                log_pi: g_lp.as_deref(),
            },
        );
        let as_tensor =
            |v: &[f32], like: &Tensor| Tensor::from_slice(v).view(like.size().as_slice());
        let mut carried = vec![self.q.carry(as_tensor(&g.q, &self.q.leaf))];
        if let Some(cut) = &self.logits {
            carried.push(cut.carry(as_tensor(&g.logits, &cut.leaf)));
        }
        for (cut, gv) in self.w.iter().zip([&g.w1, &g.b1, &g.wf, &g.v]) {
            carried.push(cut.carry(as_tensor(gv, &cut.leaf)));
        }
        if let Some(surrogate) = carried.into_iter().flatten().reduce(|a, b| a + b) {
            surrogate.backward();
        }
    }
}
