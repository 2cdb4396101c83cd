//! The agent network: pymarl's shared GRU agent, with PyTorch's initialisation set
//! explicitly (tch's defaults differ by a factor of sqrt(6)); the mixers are in
//! `train::learn::mixers`.

use crate::train::kernels;
use crate::train::kernels::agent::{AgentParams, AgentShape, AgentTape};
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

    /// The parameters in the kernel's order (`kernels::agent::AgentParams::parts`).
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
        let (q, _, tape) = kernels::agent::forward_shared(
            shape,
            &params,
            &layout.active,
            &inputs.data,
            None,
            trace,
        );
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
        kernels::agent::backward(&self.params, &self.tape, &dq, &mut grads);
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
    /// Shared with the online forward pass's tape (`kernels::agent::forward_shared`).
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

/// A Linear layer sharing this one's weights.
pub(crate) fn share_linear(l: &nn::Linear) -> nn::Linear {
    nn::Linear {
        ws: l.ws.shallow_clone(),
        bs: l.bs.as_ref().map(|b| b.shallow_clone()),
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
}
