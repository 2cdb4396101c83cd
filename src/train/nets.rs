//! The networks: pymarl's shared GRU agent and the QMIX / VDN mixers, with PyTorch's
//! initialisation set explicitly (tch's defaults differ by a factor of sqrt(6)).

use crate::train::agent_kernel::{self, AgentParams, AgentShape, AgentTape};
use crate::train::config::MixerKind;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::nn::{self, Init, Module};
use tch::{Kind, Tensor};

/// Fill `t` with U(-bound, bound) drawn from our own seeded stream: libtorch's global
/// generator is shared by every thread of the process, so initialising from it would
/// make a run depend on what else the process is doing.
pub fn fill_uniform(t: &mut Tensor, bound: f64, rng: &mut ChaCha8Rng) {
    let n = t.numel();
    let values: Vec<f32> = (0..n)
        .map(|_| rng.random_range(-bound..bound) as f32)
        .collect();
    let src = Tensor::from_slice(&values).view(t.size().as_slice());
    tch::no_grad(|| t.copy_(&src));
}

/// PyTorch's `nn.Linear` default: weights and bias U(-1/sqrt(fan_in), 1/sqrt(fan_in))
/// (kaiming_uniform with a = sqrt(5)).
pub fn torch_linear(p: nn::Path, fan_in: i64, fan_out: i64, rng: &mut ChaCha8Rng) -> nn::Linear {
    let b = 1.0 / (fan_in as f64).sqrt();
    let zero = Init::Const(0.0);
    let mut l = nn::linear(
        p,
        fan_in,
        fan_out,
        nn::LinearConfig {
            ws_init: zero,
            bs_init: Some(zero),
            bias: true,
        },
    );
    fill_uniform(&mut l.ws, b, rng);
    if let Some(bs) = l.bs.as_mut() {
        fill_uniform(bs, b, rng);
    }
    l
}

/// input (obs + last action one-hot + agent id one-hot) -> Linear 64 -> ReLU ->
/// GRU cell 64 -> Linear n_actions. One network shared by all agents.
#[derive(Debug)]
pub struct AgentNet {
    fc1: nn::Linear,
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
    fc2: nn::Linear,
    pub hidden: i64,
    pub n_actions: i64,
}

impl AgentNet {
    pub fn new(
        p: &nn::Path,
        input_dim: i64,
        hidden: i64,
        n_actions: i64,
        rng: &mut ChaCha8Rng,
    ) -> AgentNet {
        // PyTorch's GRUCell: every weight and bias U(-1/sqrt(hidden), 1/sqrt(hidden)).
        let b = 1.0 / (hidden as f64).sqrt();
        let g = p / "rnn";
        let fc1 = torch_linear(p / "fc1", input_dim, hidden, rng);
        let mut var = |name: &str, shape: &[i64]| {
            let mut t = g.var(name, shape, Init::Const(0.0));
            fill_uniform(&mut t, b, rng);
            t
        };
        let w_ih = var("weight_ih", &[3 * hidden, hidden]);
        let w_hh = var("weight_hh", &[3 * hidden, hidden]);
        let b_ih = var("bias_ih", &[3 * hidden]);
        let b_hh = var("bias_hh", &[3 * hidden]);
        AgentNet {
            fc1,
            w_ih,
            w_hh,
            b_ih,
            b_hh,
            fc2: torch_linear(p / "fc2", hidden, n_actions, rng),
            hidden,
            n_actions,
        }
    }

    /// Whole sequences at once: inputs [B, T, n, in] -> Q [B, T, n, A]. The input layer
    /// and the GRU's input projection run as one GEMM over all steps (libtorch's CPU GRU
    /// precomputes them); only the recurrent part loops over time.
    pub fn forward_seq(&self, inputs: &Tensor) -> Tensor {
        let s = inputs.size();
        let (b, t, n) = (s[0], s[1], s[2]);
        let x = self.fc1.forward(inputs).relu();
        let x = x.permute([1, 0, 2, 3]).reshape([t, b * n, self.hidden]);
        let h0 = Tensor::zeros([1, b * n, self.hidden], (Kind::Float, inputs.device()));
        let params = [&self.w_ih, &self.w_hh, &self.b_ih, &self.b_hh];
        let (out, _) = x.gru(&h0, &params, true, 1, 0.0, true, false, false);
        let q = self.fc2.forward(&out);
        q.reshape([t, b, n, self.n_actions]).permute([1, 0, 2, 3])
    }

    /// The parameters in the kernel's order (`agent_kernel::AgentParams::parts`).
    pub fn parameters(&self) -> [&Tensor; 8] {
        [
            &self.fc1.ws,
            linear_bias(&self.fc1),
            &self.w_ih,
            &self.w_hh,
            &self.b_ih,
            &self.b_hh,
            &self.fc2.ws,
            linear_bias(&self.fc2),
        ]
    }

    /// A copy of the weights as plain data for the fused kernel.
    pub fn kernel_params(&self) -> AgentParams {
        let [w1, b1, w_ih, w_hh, b_ih, b_hh, w2, b2] = self.parameters().map(tensor_data);
        AgentParams {
            w1,
            b1,
            w_ih,
            w_hh,
            b_ih,
            b_hh,
            w2,
            b2,
        }
    }

    pub fn kernel_shape(&self, input: usize) -> AgentShape {
        AgentShape {
            input,
            hidden: self.hidden as usize,
            actions: self.n_actions as usize,
        }
    }

    /// `forward_seq` through the fused kernel (`agent_kernel`) on packed inputs: Q
    /// [B, T, n, A] with no autograd graph (zero on the steps past each episode's run),
    /// and with `trace` the tape for `AgentTrace::backward`; Q is then a leaf that
    /// requires grad, so that the loss built on it hands back dL/dQ.
    pub fn forward_seq_fused(
        &self,
        inputs: &PackedInputs,
        trace: bool,
    ) -> (Tensor, Option<AgentTrace>) {
        let layout = &inputs.layout;
        let shape = self.kernel_shape(inputs.width);
        let params = self.kernel_params();
        let (q, _, tape) =
            agent_kernel::forward_shared(shape, &params, &layout.active, &inputs.data, None, trace);
        let q = layout.unpack(&q, shape.actions);
        let dims = [layout.b, layout.t, layout.n, shape.actions].map(|v| v as i64);
        let q = Tensor::from_slice(&q).view(dims).to_device(inputs.device);
        match tape {
            Some(tape) => {
                let q = q.set_requires_grad(true);
                let trace = AgentTrace {
                    q: q.shallow_clone(),
                    params,
                    tape,
                    layout: layout.clone(),
                };
                (q, Some(trace))
            }
            None => (q, None),
        }
    }

    /// Add `grads` to the parameters' gradients through autograd (a linear surrogate
    /// sum_p <p, g_p> whose gradient is g), so that they accumulate exactly as
    /// libtorch's own backward would, defined or not.
    pub fn accumulate_grads(&self, grads: &AgentParams) {
        let surrogate = self
            .parameters()
            .iter()
            .zip(grads.parts())
            .map(|(p, g)| {
                let g = Tensor::from_slice(g)
                    .view(p.size().as_slice())
                    .to_device(p.device());
                (*p * g).sum(Kind::Float)
            })
            .reduce(|a, b| a + b)
            .expect("eight parameters");
        surrogate.backward();
    }

    /// The same network sharing this one's weights (no copy): a handle that can be
    /// moved to another thread (tch's tensors are Send, not Sync).
    pub fn share(&self) -> AgentNet {
        AgentNet {
            fc1: share_linear(&self.fc1),
            w_ih: self.w_ih.shallow_clone(),
            w_hh: self.w_hh.shallow_clone(),
            b_ih: self.b_ih.shallow_clone(),
            b_hh: self.b_hh.shallow_clone(),
            fc2: share_linear(&self.fc2),
            hidden: self.hidden,
            n_actions: self.n_actions,
        }
    }

    /// One step through libtorch's GRU cell: inputs [N, in], h [N, hidden] -> (Q [N, A],
    /// h'). The actor runs the fused kernel instead; this is its reference in the tests.
    pub fn step(&self, inputs: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let x = self.fc1.forward(inputs).relu();
        let h = x.gru_cell(
            h,
            &self.w_ih,
            &self.w_hh,
            Some(&self.b_ih),
            Some(&self.b_hh),
        );
        (self.fc2.forward(&h), h)
    }
}

/// The fused forward's record: Q (the leaf the loss was built on), the weights it used
/// and the kernel's tape.
pub struct AgentTrace {
    q: Tensor,
    params: AgentParams,
    tape: AgentTape,
    layout: SeqLayout,
}

impl AgentTrace {
    /// The parameters' gradients, once the loss's backward has filled dL/dQ (zero when
    /// the loss did not reach Q).
    pub fn backward(&self) -> AgentParams {
        let a = self.tape.shape.actions;
        let mut grads = AgentParams::zeros(self.tape.shape);
        let g = self.q.grad();
        if !g.defined() {
            return grads;
        }
        let dq = with_tensor_data(&g, |full| self.layout.pack(full, a));
        agent_kernel::backward(&self.params, &self.tape, &dq, &mut grads);
        grads
    }
}

fn linear_bias(l: &nn::Linear) -> &Tensor {
    l.bs.as_ref()
        .expect("the agent's linear layers have biases")
}

/// A tensor's values as a flat Vec (row-major), from any device.
pub fn tensor_data(t: &Tensor) -> Vec<f32> {
    let flat = t
        .detach()
        .to_device(tch::Device::Cpu)
        .contiguous()
        .view([-1]);
    Vec::try_from(&flat).expect("f32 tensor")
}

/// A tensor's values as a flat slice (row-major), held for as long as a kernel needs
/// them: in place for an f32 CPU tensor (its contiguous self, no copy unless it is a
/// strided view), copied out otherwise. The tensor must not be written in place while
/// this is alive (the learner's activations and batch tensors are not).
pub enum HostValues {
    InPlace(Tensor),
    Copied(Vec<f32>),
}

impl HostValues {
    pub fn of(t: &Tensor) -> HostValues {
        if t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float {
            HostValues::InPlace(t.contiguous())
        } else {
            HostValues::Copied(tensor_data(t))
        }
    }

    pub fn as_slice(&self) -> &[f32] {
        match self {
            HostValues::InPlace(c) if c.numel() > 0 => {
                // SAFETY: `c` is a contiguous f32 tensor in CPU memory holding `numel`
                // values; it lives as long as `self`, and nothing writes to it meanwhile.
                unsafe { std::slice::from_raw_parts(c.data_ptr() as *const f32, c.numel()) }
            }
            HostValues::InPlace(_) => &[],
            HostValues::Copied(v) => v,
        }
    }
}

/// `f` on a tensor's values as a flat slice (`HostValues`: in place when it can be).
pub fn with_tensor_data<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> R {
    f(HostValues::of(t).as_slice())
}

/// Which cells of a [B, T, n, ...] batch the fused kernel runs, and in what order:
/// episode e's first `steps` of T (its real steps and the bootstrap step after them;
/// everything later is masked out of every loss), time-major, episodes longest first,
/// so that the ones still running at each step are a prefix (`agent_kernel`'s packed
/// sequences).
#[derive(Debug, Clone)]
pub struct SeqLayout {
    b: usize,
    t: usize,
    n: usize,
    /// Batch indices, longest episode first (ties in batch order).
    order: Vec<usize>,
    /// Steps run by each episode of `order`.
    steps: Vec<usize>,
    /// Rows per step: n x the episodes still running.
    active: Vec<usize>,
}

impl SeqLayout {
    /// `steps[e]` steps of episode e (capped at T); every step when None.
    pub fn new(b: usize, t: usize, n: usize, steps: Option<&[usize]>) -> SeqLayout {
        let lens: Vec<usize> = match steps {
            Some(s) => {
                assert_eq!(s.len(), b, "one length per episode");
                s.iter().map(|&l| l.min(t)).collect()
            }
            None => vec![t; b],
        };
        let mut order: Vec<usize> = (0..b).collect();
        order.sort_by_key(|&e| std::cmp::Reverse(lens[e]));
        let steps: Vec<usize> = order.iter().map(|&e| lens[e]).collect();
        let active = (0..t)
            .map(|step| n * steps.iter().take_while(|&&l| l > step).count())
            .collect();
        SeqLayout {
            b,
            t,
            n,
            order,
            steps,
            active,
        }
    }

    /// The batch-major cell (e * T + step) of each packed block of n rows, in order.
    fn cells(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.t).flat_map(move |step| {
            self.order
                .iter()
                .zip(&self.steps)
                .take_while(move |&(_, &l)| l > step)
                .map(move |(&e, _)| e * self.t + step)
        })
    }

    /// [B, T, n, width] -> the packed rows [M, width].
    pub fn pack(&self, full: &[f32], width: usize) -> Vec<f32> {
        let span = self.n * width;
        assert_eq!(full.len(), self.b * self.t * span, "[B, T, n, width]");
        let mut out = Vec::with_capacity(self.active.iter().sum::<usize>() * width);
        for cell in self.cells() {
            out.extend_from_slice(&full[cell * span..(cell + 1) * span]);
        }
        out
    }

    /// The packed rows [M, width] -> [B, T, n, width], zeros where nothing ran.
    pub fn unpack(&self, packed: &[f32], width: usize) -> Vec<f32> {
        let span = self.n * width;
        let mut out = vec![0f32; self.b * self.t * span];
        for (block, cell) in self.cells().enumerate() {
            out[cell * span..(cell + 1) * span]
                .copy_from_slice(&packed[block * span..(block + 1) * span]);
        }
        out
    }
}

/// A batch's agent inputs packed for the fused kernel, once for the online and the
/// target network.
pub struct PackedInputs {
    layout: SeqLayout,
    width: usize,
    /// Shared with the online forward pass's tape (`agent_kernel::forward_shared`).
    data: std::sync::Arc<Vec<f32>>,
    device: tch::Device,
}

impl PackedInputs {
    /// `inputs` [B, T, n, D]; episode e runs `steps[e]` steps (all T when None).
    pub fn new(inputs: &Tensor, steps: Option<&[usize]>) -> PackedInputs {
        let s = inputs.size();
        let (b, t, n, d) = (s[0] as usize, s[1] as usize, s[2] as usize, s[3] as usize);
        let layout = SeqLayout::new(b, t, n, steps);
        let data = std::sync::Arc::new(with_tensor_data(inputs, |full| layout.pack(full, d)));
        PackedInputs {
            layout,
            width: d,
            data,
            device: inputs.device(),
        }
    }
}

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

/// A Linear layer sharing this one's weights.
fn share_linear(l: &nn::Linear) -> nn::Linear {
    nn::Linear {
        ws: l.ws.shallow_clone(),
        bs: l.bs.as_ref().map(|b| b.shallow_clone()),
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

/// A mixer with its per-state part evaluated: apply it to utility variants.
pub enum Mixing {
    Qmix(MixWeights),
    Vdn,
}

impl Mixing {
    pub fn apply(&self, qs: &Tensor) -> Tensor {
        match self {
            Mixing::Qmix(w) => w.apply(qs),
            Mixing::Vdn => qs.sum_dim_intlist([-1i64].as_slice(), false, Kind::Float),
        }
    }

    /// B_i = sum_a pi_i(a) f(q with q_i := Q_i(a)): chosen [N, n], q_all and pi
    /// [N, n, A] -> [N, n]. VDN's f is a sum, so B_i = sum_j q_j + E_pi[Q_i] - q_i.
    pub fn counterfactual_baseline(&self, chosen: &Tensor, q_all: &Tensor, pi: &Tensor) -> Tensor {
        match self {
            Mixing::Qmix(w) => w.counterfactual_baseline(chosen, q_all, pi),
            Mixing::Vdn => {
                let sum = |t: &Tensor, dim: i64, keep: bool| {
                    t.sum_dim_intlist([dim].as_slice(), keep, Kind::Float)
                };
                sum(chosen, -1, true) + sum(&(pi * q_all), -1, false) - chosen
            }
        }
    }
}

#[derive(Debug)]
pub enum Mixer {
    Qmix(QMixer),
    Vdn,
    None,
}

impl Mixer {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        kind: MixerKind,
        p: &nn::Path,
        state_dim: i64,
        n_agents: i64,
        embed: i64,
        layers: u32,
        hyper_embed: i64,
        rng: &mut ChaCha8Rng,
    ) -> Mixer {
        match kind {
            MixerKind::Qmix => Mixer::Qmix(QMixer::new(
                p,
                state_dim,
                n_agents,
                embed,
                layers,
                hyper_embed,
                rng,
            )),
            MixerKind::Vdn => Mixer::Vdn,
            MixerKind::None => Mixer::None,
        }
    }

    /// The same mixer sharing this one's weights (movable to another thread).
    pub fn share(&self) -> Mixer {
        match self {
            Mixer::Qmix(m) => Mixer::Qmix(m.share()),
            Mixer::Vdn => Mixer::Vdn,
            Mixer::None => Mixer::None,
        }
    }

    /// Evaluate the state-conditioned part once (QMIX's hypernetworks).
    pub fn mixing(&self, states: &Tensor) -> Mixing {
        match self {
            Mixer::Qmix(m) => Mixing::Qmix(m.weights(states)),
            Mixer::Vdn => Mixing::Vdn,
            Mixer::None => panic!("IQL has no mixer"),
        }
    }

    /// qs [N, K, n], states [N, S] -> [N, K]; `None` has no joint value (IQL) and is
    /// handled by the learner.
    pub fn forward(&self, qs: &Tensor, states: &Tensor) -> Tensor {
        match self {
            Mixer::Qmix(m) => m.forward(qs, states),
            Mixer::Vdn => qs.sum_dim_intlist([-1i64].as_slice(), false, Kind::Float),
            Mixer::None => panic!("IQL has no mixer"),
        }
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

    /// Borrowed values are the copied ones: of a narrowed view (the learner's split
    /// batch), of a transposed one (made contiguous first) and of an empty tensor.
    #[test]
    fn borrowed_tensor_data_equals_the_copy() {
        let t = Tensor::arange(24, (tch::Kind::Float, Device::Cpu)).view([4, 3, 2]);
        for v in [t.narrow(0, 1, 2), t.transpose(0, 2), t.narrow(0, 0, 0)] {
            assert_eq!(with_tensor_data(&v, |x| x.to_vec()), tensor_data(&v));
        }
        assert_eq!(with_tensor_data(&t.narrow(0, 3, 1), |x| x[0]), 18.0);
    }

    /// Episodes of 2, 4 and 1 steps of T = 4, two agents: packed longest first, step by
    /// step, and unpacked back with zeros where nothing ran.
    #[test]
    fn a_layout_packs_the_running_steps_longest_first() {
        let (b, t, n, w) = (3, 4, 2, 1);
        let layout = SeqLayout::new(b, t, n, Some(&[2, 9, 1]));
        assert_eq!(layout.order, vec![1, 0, 2]);
        assert_eq!(layout.steps, vec![4, 2, 1]);
        assert_eq!(layout.active, vec![6, 4, 2, 2]);
        // Cell value = 100 e + 10 step + agent.
        let full: Vec<f32> = (0..b * t * n)
            .map(|i| (100 * (i / (t * n)) + 10 * (i / n % t) + i % n) as f32)
            .collect();
        let packed = layout.pack(&full, w);
        let want = [
            100., 101., 0., 1., 200., 201., // step 0: episodes 1, 0, 2
            110., 111., 10., 11., // step 1: episodes 1, 0
            120., 121., 130., 131., // steps 2 and 3: episode 1
        ];
        assert_eq!(packed, want);
        let back = layout.unpack(&packed, w);
        for (i, (&got, &orig)) in back.iter().zip(&full).enumerate() {
            let (e, step) = (i / (t * n), i / n % t);
            let ran = step < [2, 4, 1][e];
            assert_eq!(got, if ran { orig } else { 0.0 }, "cell {i}");
        }
        // No lengths: every step of every episode, in batch order.
        let dense = SeqLayout::new(b, t, n, None);
        assert_eq!(dense.active, vec![6; 4]);
        assert_eq!(dense.unpack(&dense.pack(&full, w), w), full);
    }

    #[test]
    fn init_bounds_follow_pytorch() {
        tch::manual_seed(0);
        let vs = VarStore::new(Device::Cpu);
        let agent = AgentNet::new(&vs.root(), 100, 64, 9, &mut rng());
        let fc1_bound = 1.0 / 10.0;
        let max = agent.fc1.ws.abs().max().double_value(&[]);
        assert!(max <= fc1_bound && max > 0.9 * fc1_bound, "{max}");
        let gru_max = agent.w_hh.abs().max().double_value(&[]);
        assert!(gru_max <= 0.125 && gru_max > 0.11, "{gru_max}");
    }

    #[test]
    fn sequence_forward_equals_stepping_cells() {
        tch::manual_seed(1);
        let vs = VarStore::new(Device::Cpu);
        let agent = AgentNet::new(&vs.root(), 7, 16, 5, &mut rng());
        let inputs = Tensor::randn([2, 4, 3, 7], (Kind::Float, Device::Cpu));
        let q_seq = agent.forward_seq(&inputs);
        assert_eq!(q_seq.size(), vec![2, 4, 3, 5]);
        let mut h = Tensor::zeros([6, 16], (Kind::Float, Device::Cpu));
        for t in 0..4 {
            let x = inputs.select(1, t).reshape([6, 7]);
            let (q, h2) = agent.step(&x, &h);
            h = h2;
            let diff = (q.reshape([2, 3, 5]) - q_seq.select(1, t))
                .abs()
                .max()
                .double_value(&[]);
            assert!(diff < 1e-5, "t={t}: {diff}");
        }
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
