//! The multiply-adds of one training step's matrix products, counted from the networks'
//! shapes (plain numbers in, plain numbers out). Every implementation of the same step
//! (pymarl's Python, libtorch's ops, the fused kernels) has to do this arithmetic, so a
//! step's time read against it at the CPU's GEMM rate says how far the step is from the
//! fastest it could be there, and how large a speed-up over another implementation can
//! be at most (`clmarl bench learner` prints it).

/// One linear product of a network, per row: `inputs` x `outputs` multiply-adds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Product {
    pub inputs: usize,
    pub outputs: usize,
    /// The input is the batch's data (observations, states): no gradient flows to it, so
    /// the backward pass skips its dX product.
    pub input_is_data: bool,
}

impl Product {
    fn macs(self) -> usize {
        self.inputs * self.outputs
    }
}

/// The agent network's products per (episode, step, agent) row: fc1, the GRU's input and
/// recurrent products (three gates each), fc2.
pub fn agent_products(input: usize, hidden: usize, actions: usize) -> Vec<Product> {
    let p = |inputs, outputs, input_is_data| Product {
        inputs,
        outputs,
        input_is_data,
    };
    vec![
        p(input, hidden, true),
        p(hidden, 3 * hidden, false),
        p(hidden, 3 * hidden, false),
        p(hidden, actions, false),
    ]
}

/// QMIX's mixer per (episode, step) row: the hypernetworks reading the state (one layer,
/// or two with `hypernet_embed` between), hyper_b1, V's two layers, and the mixing itself
/// (the utilities times W1, then the hidden layer times w_final).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QmixShape {
    pub state: usize,
    pub n_agents: usize,
    pub embed: usize,
    /// None: one-layer hypernetworks.
    pub hypernet_embed: Option<usize>,
}

impl QmixShape {
    pub fn products(&self) -> Vec<Product> {
        let (s, e, n) = (self.state, self.embed, self.n_agents);
        let p = |inputs, outputs, input_is_data| Product {
            inputs,
            outputs,
            input_is_data,
        };
        let hyper = |out: usize| match self.hypernet_embed {
            Some(h) => vec![p(s, h, true), p(h, out, false)],
            None => vec![p(s, out, true)],
        };
        let mut out = hyper(e * n);
        out.extend(hyper(e));
        out.extend([p(s, e, true), p(s, e, true), p(e, 1, false)]);
        out
    }

    /// The mixing's own multiply-adds per row: [1, n] x [n, E], then [1, E] x [E, 1].
    fn mixing_macs(&self) -> usize {
        self.n_agents * self.embed + self.embed
    }
}

/// The rows a step runs its networks over, and their shapes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepShape {
    /// Agent-network rows: the (episode, step, agent) cells computed, the bootstrap step
    /// included (B x (T + 1) x n on a full-length batch).
    pub agent_rows: usize,
    /// Mixer rows: the (episode, step) states mixed (B x T).
    pub mixer_rows: usize,
    pub agent: Vec<Product>,
    /// None for VDN's sum and IQL (no products).
    pub qmix: Option<QmixShape>,
}

/// Multiply-adds of one step, by network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepArithmetic {
    pub agent_macs: f64,
    pub mixer_macs: f64,
}

impl StepArithmetic {
    /// Each multiply-add is two floating-point operations.
    pub fn gflop(&self) -> f64 {
        2.0 * (self.agent_macs + self.mixer_macs) / 1e9
    }

    /// The fastest the step's products can run: all of them at `gflops_per_thread` on
    /// each of `threads` threads at once.
    pub fn floor_ms(&self, gflops_per_thread: f64, threads: usize) -> f64 {
        self.gflop() / (gflops_per_thread * threads.max(1) as f64) * 1e3
    }
}

/// Per row of a network with a target copy: each product runs in the online forward, the
/// target forward and the weight gradient, and where its input is not data also in the
/// input gradient.
fn per_row(products: &[Product]) -> usize {
    products
        .iter()
        .map(|p| p.macs() * if p.input_is_data { 3 } else { 4 })
        .sum()
}

/// The step's arithmetic: the online and target agent networks over every agent row and
/// the online backward; the online and target mixers over every mixer row and the online
/// backward (the mixing runs forward twice and backward for the utilities and W1, and
/// for the hidden layer and w_final).
pub fn step_arithmetic(shape: &StepShape) -> StepArithmetic {
    let agent = per_row(&shape.agent) * shape.agent_rows;
    let mixer = shape
        .qmix
        .map(|q| (per_row(&q.products()) + 4 * q.mixing_macs()) * shape.mixer_rows)
        .unwrap_or(0);
    StepArithmetic {
        agent_macs: agent as f64,
        mixer_macs: mixer as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 3m in the arena: 3 agents, 9 actions, obs 30, state 48; batch 32 of 60 steps.
    fn three_m() -> StepShape {
        StepShape {
            agent_rows: 32 * 61 * 3,
            mixer_rows: 32 * 60,
            agent: agent_products(30 + 9 + 3, 64, 9),
            qmix: Some(QmixShape {
                state: 48,
                n_agents: 3,
                embed: 32,
                hypernet_embed: Some(64),
            }),
        }
    }

    #[test]
    fn three_m_agent_network_written_out() {
        // Forward per row: fc1 42x64, W_ih and W_hh 64x192 each, fc2 64x9. The step runs
        // it online and on the target, and backward: dW of all four, dX of the last three.
        let forward = 42 * 64 + 2 * 64 * 192 + 64 * 9;
        let backward = forward + (2 * 64 * 192 + 64 * 9);
        let expected = (2 * forward + backward) * 32 * 61 * 3;
        let a = step_arithmetic(&three_m());
        assert_eq!(a.agent_macs, expected as f64);
        // The figure docs/training.md quotes for a 3m step's agent network.
        assert!((2.0 * a.agent_macs / 1e9 - 1.27).abs() < 0.01);
    }

    #[test]
    fn three_m_mixer_written_out() {
        // hyper_w1 48x64 then 64x96, hyper_w_final 48x64 then 64x32, hyper_b1 48x32,
        // V 48x32 then 32x1; the mixing 3x32 then 32x1.
        let from_state = 48 * 64 + 48 * 64 + 48 * 32 + 48 * 32;
        let hidden = 64 * 96 + 64 * 32 + 32;
        let mixing = 3 * 32 + 32;
        let per_row = 3 * from_state + 4 * hidden + 4 * mixing;
        let a = step_arithmetic(&three_m());
        assert_eq!(a.mixer_macs, (per_row * 32 * 60) as f64);
        assert!((2.0 * a.mixer_macs / 1e9 - 0.23).abs() < 0.01);
    }

    #[test]
    fn vdn_and_iql_mix_without_products_and_one_layer_hypernets_cost_less() {
        let mut s = three_m();
        let two_layers = step_arithmetic(&s).mixer_macs;
        s.qmix.as_mut().unwrap().hypernet_embed = None;
        let one_layer = step_arithmetic(&s).mixer_macs;
        assert!(0.0 < one_layer && one_layer < two_layers);
        let agent = step_arithmetic(&s).agent_macs;
        s.qmix = None;
        let vdn = step_arithmetic(&s);
        assert_eq!((vdn.agent_macs, vdn.mixer_macs), (agent, 0.0));
    }

    #[test]
    fn the_floor_divides_the_work_over_threads() {
        let a = StepArithmetic {
            agent_macs: 1.0e9,
            mixer_macs: 0.5e9,
        };
        assert_eq!(a.gflop(), 3.0);
        assert!((a.floor_ms(30.0, 1) - 100.0).abs() < 1e-9);
        assert!((a.floor_ms(30.0, 2) - 50.0).abs() < 1e-9);
    }
}
