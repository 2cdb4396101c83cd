//! The Q-learner: QMIX / VDN / IQL with pymarl's loss, and CGRPA infused into the
//! utilities (paper and reference-code variants).

use crate::train::config::cgrpa::{
    CgrpaConfig, CgrpaLosses, CgrpaVariant, GroupPolicy, PolicySource, TargetArgmax,
};
use crate::train::config::{LearnerConfig, MixerKind};
use crate::train::kernels::agent::AgentParams;
use crate::train::learn::buffer::{Batch, Dims};
use crate::train::learn::cgrpa::CgrpaTerms;
use crate::train::learn::fused_cgrpa::{self, CgrpaTrace};
use crate::train::learn::mixers::{self, Mixer, MixerShape, Mixing};
use crate::train::learn::nets::{AgentNet, AgentTrace, PackedInputs, tensor_data};
use crate::train::learn::optim::{Optimizer, OptimizerSettings};
use anyhow::{Result, bail};
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// What one gradient step measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainStats {
    pub loss: f64,
    pub td_loss: f64,
    pub grad_norm: f64,
    pub td_error_abs: f64,
    pub q_taken_mean: f64,
    pub target_mean: f64,
    /// CGRPA: mean and standard deviation of A_i over alive agents and valid steps.
    pub adv_mean: f64,
    pub adv_std: f64,
    pub kl_mean: f64,
    /// Share of the TD loss in the total loss (1 without CGRPA's KL term).
    pub td_fraction: f64,
}

/// Tensors of one batch on the learner's device.
pub struct BatchTensors {
    pub inputs: Tensor,
    pub state: Tensor,
    pub avail: Tensor,
    pub actions: Tensor,
    pub reward: Tensor,
    pub terminated: Tensor,
    pub filled: Tensor,
}

impl BatchTensors {
    pub fn new(b: &Batch, d: &Dims, device: Device) -> BatchTensors {
        let (bs, t, n) = (b.b as i64, b.t as i64, d.n_agents as i64);
        let f = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(device);
        BatchTensors {
            inputs: f(&b.inputs, &[bs, t + 1, n, d.agent_input() as i64]),
            state: f(&b.state, &[bs, t + 1, d.state as i64]),
            avail: f(&b.avail, &[bs, t + 1, n, d.n_actions as i64]),
            actions: Tensor::from_slice(&b.actions)
                .reshape([bs, t, n])
                .to_device(device),
            reward: f(&b.reward, &[bs, t]),
            terminated: f(&b.terminated, &[bs, t]),
            filled: f(&b.filled, &[bs, t]),
        }
    }
}

impl BatchTensors {
    /// The first `k` episodes and the rest (views, no copies).
    pub fn split(&self, k: i64) -> (BatchTensors, BatchTensors) {
        let b = self.reward.size()[0];
        let part = |start: i64, len: i64| {
            let cut = |x: &Tensor| x.narrow(0, start, len);
            BatchTensors {
                inputs: cut(&self.inputs),
                state: cut(&self.state),
                avail: cut(&self.avail),
                actions: cut(&self.actions),
                reward: cut(&self.reward),
                terminated: cut(&self.terminated),
                filled: cut(&self.filled),
            }
        };
        (part(0, k), part(k, b - k))
    }
}

const NEG: f64 = -9_999_999.0;

/// CGRPA's policies and its KL term, as the project reads the paper: pi_i the softmax of
/// Q_i / T over agent i's available actions, the group policy pi_g their mean over the
/// living agents, renormalised on agent i's available actions, and KL_i =
/// KL(pi_i || pi_g) (zero for dead agents). Shapes: q_all, avail [N, n, A]; returns
/// (log pi [N, n, A], pi [N, n, A], KL [N, n]).
///
/// Under SMAC's masks this KL is biased against attacking: an attack is available only to
/// the agents in range of its target, so the group mean under-weights it against an
/// in-range agent's own policy, and the term's gradient lowers that agent's attack
/// utilities (docs/training.md, "CGRPA's KL under SMAC's action masks"; tests/learner.rs).
/// `cgrpa.group_policy = "available"` averages each action over the agents that may take
/// it instead.
pub fn policies_and_kl(
    cfg: &CgrpaConfig,
    scores: &Tensor,
    avail: &Tensor,
) -> (Tensor, Tensor, Tensor) {
    let alive = avail.select(2, 1);
    let scaled = if cfg.temperature == 1.0 {
        scores.shallow_clone()
    } else {
        scores / cfg.temperature
    };
    let logits = scaled.masked_fill(&avail.eq(0.0), NEG);
    let log_pi = logits.log_softmax(-1, Kind::Float);
    let pi = log_pi.exp();
    let alive_w = alive.unsqueeze(-1);
    let pi_g = match cfg.group_policy {
        GroupPolicy::LivingMean => {
            let count = alive
                .sum_dim_intlist([1i64].as_slice(), true, Kind::Float)
                .clamp_min(1.0);
            (&pi * &alive_w).sum_dim_intlist([1i64].as_slice(), false, Kind::Float) / &count
        }
        GroupPolicy::Available => {
            // Each action's mean over the living agents that may take it.
            let w = avail * &alive_w;
            let count = w
                .sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
                .clamp_min(1.0);
            (&pi * &w).sum_dim_intlist([1i64].as_slice(), false, Kind::Float) / count
        }
    };
    let pi_g_i = pi_g.unsqueeze(1) * avail;
    let norm = pi_g_i
        .sum_dim_intlist([-1i64].as_slice(), true, Kind::Float)
        .clamp_min(cfg.kl_epsilon);
    let log_pi_g = (pi_g_i / norm + cfg.kl_epsilon).log();
    let kl = ((&pi * (&log_pi - log_pi_g)) * avail).sum_dim_intlist(
        [-1i64].as_slice(),
        false,
        Kind::Float,
    ) * &alive;
    (log_pi, pi, kl)
}

/// The paper's counterfactual group-relative advantage. All agents and actions at once:
/// the mixer's hypernetwork weights (`mixing`, computed once per state) score the plain
/// joint utility and the n x |A| counterfactual ones (`Mixing::counterfactual_baseline`,
/// a fused kernel on the CPU).
/// Shapes: q_all [N, n, A], avail [N, n, A], chosen [N, n]; `policy_logits` [N, n, A]
/// where pi_i is a network of its own (`cgrpa.policy = "network"`), else pi_i is the
/// softmax of q_all. Returns the terms and the plain Q_tot = f(q, s) [N].
pub fn cgrpa_paper(
    cfg: &CgrpaConfig,
    mixing: &Mixing,
    q_all: &Tensor,
    policy_logits: Option<&Tensor>,
    avail: &Tensor,
    chosen: &Tensor,
) -> (CgrpaTerms, Tensor) {
    let s = q_all.size();
    let (nb, n) = (s[0], s[1]);
    let alive = avail.select(2, 1); // stop is available to every living unit
    let (log_pi, pi, kl) = policies_and_kl(cfg, policy_logits.unwrap_or(q_all), avail);
    // A policy network enters the advantage detached: only the KL and policy-gradient
    // terms train it, and the TD loss reaches Q alone.
    let (pi_b, kl_b) = match policy_logits {
        Some(_) => (pi.detach(), kl.detach()),
        None => (pi.shallow_clone(), kl.shallow_clone()),
    };
    // Counterfactual utilities: variant (i, a) replaces q_i by Q_i(a).
    let q_tot = mixing.apply(&chosen.view([nb, 1, n])).view([nb]);
    let baseline = mixing.counterfactual_baseline(chosen, q_all, &pi_b);
    let advantage = (q_tot.unsqueeze(-1) - baseline - kl_b * cfg.alpha) * &alive;
    (
        CgrpaTerms {
            advantage,
            kl,
            log_pi: Some(log_pi),
            alive,
        },
        q_tot,
    )
}

/// The authors' code: A_i = Q_i(u_i) - mean_j Q_j(u_i), the mean over alive agents j for
/// which action u_i is available (the authors' code averages over all agents).
pub fn cgrpa_reference(
    q_all: &Tensor,
    avail: &Tensor,
    actions: &Tensor,
    chosen: &Tensor,
) -> CgrpaTerms {
    let s = q_all.size();
    let (nb, n) = (s[0], s[1]);
    let alive = avail.select(2, 1);
    // others[N, i, j] = Q_j(u_i)
    let idx = actions.view([nb, 1, n]).expand([nb, n, n], false);
    let others = q_all.gather(2, &idx, false); // [N, j, i]
    let ok = avail.gather(2, &idx, false) * alive.view([nb, n, 1]);
    let mean = (&others * &ok).sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
        / ok.sum_dim_intlist([1i64].as_slice(), false, Kind::Float)
            .clamp_min(1.0);
    let advantage = (chosen - mean) * &alive;
    CgrpaTerms {
        kl: advantage.zeros_like(),
        advantage,
        log_pi: None,
        alive,
    }
}

pub struct Learner {
    pub dims: Dims,
    pub device: Device,
    mixer_kind: MixerKind,
    gamma: f64,
    double_q: bool,
    td_lambda: Option<f64>,
    grad_clip: f64,
    cgrpa: CgrpaConfig,
    /// 1: the whole batch on this thread; 2: two halves on two threads.
    threads: usize,
    compute: Compute,
    pub agent_vs: VarStore,
    pub agent: AgentNet,
    pub mixer_vs: VarStore,
    /// None for IQL.
    pub mixer: Option<Mixer>,
    pub target_agent_vs: VarStore,
    target_agent: AgentNet,
    pub target_mixer_vs: VarStore,
    target_mixer: Option<Mixer>,
    /// pi_i as a network of its own (`cgrpa.policy = "network"`), in the agents'
    /// VarStore (so the optimizer, the checkpoints and the target copy carry it).
    policy: Option<AgentNet>,
    pub optimizer: Optimizer,
}

/// The learner's networks: the agents (with CGRPA's policy network where it has one)
/// and the mixer.
struct Built {
    agent_vs: VarStore,
    agent: AgentNet,
    mixer_vs: VarStore,
    mixer: Option<Mixer>,
    policy: Option<AgentNet>,
}

fn build(cfg: &LearnerConfig, d: &Dims, device: Device) -> Built {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x1417);
    let agent_vs = VarStore::new(device);
    let agent = AgentNet::new(
        &agent_vs.root(),
        d.agent_input() as i64,
        cfg.rnn_hidden_dim,
        d.n_actions as i64,
        &mut rng,
    );
    let mixer_vs = VarStore::new(device);
    let shape = MixerShape {
        state_dim: d.state as i64,
        n_agents: d.n_agents as i64,
        embed: cfg.mixing_embed_dim,
        hypernet_layers: cfg.hypernet_layers,
        hypernet_embed: cfg.hypernet_embed,
    };
    let mixer = mixers::build(cfg.mixer, &mixer_vs.root(), shape, &mut rng);
    // Drawn after the others, so that they start as they do without it.
    let policy = (cfg.cgrpa.policy == PolicySource::Network
        && cfg.cgrpa.variant == CgrpaVariant::Paper)
        .then(|| {
            AgentNet::new(
                &(agent_vs.root() / "policy"),
                d.agent_input() as i64,
                cfg.rnn_hidden_dim,
                d.n_actions as i64,
                &mut rng,
            )
        });
    Built {
        agent_vs,
        agent,
        mixer_vs,
        mixer,
        policy,
    }
}

impl Learner {
    pub fn new(cfg: &LearnerConfig, dims: Dims, device: Device) -> Learner {
        let Built {
            agent_vs,
            agent,
            mixer_vs,
            mixer,
            policy,
        } = build(cfg, &dims, device);
        let Built {
            agent_vs: mut target_agent_vs,
            agent: target_agent,
            mixer_vs: mut target_mixer_vs,
            mixer: target_mixer,
            ..
        } = build(cfg, &dims, device);
        target_agent_vs.copy(&agent_vs).expect("same architecture");
        target_mixer_vs.copy(&mixer_vs).expect("same architecture");
        let mut params = agent_vs.trainable_variables();
        params.extend(mixer_vs.trainable_variables());
        let optimizer = Optimizer::new(
            OptimizerSettings {
                kind: cfg.optimizer,
                lr: cfg.lr,
                alpha: cfg.optim_alpha,
                eps: cfg.optim_eps,
                beta1: cfg.adam_beta1,
                beta2: cfg.adam_beta2,
                weight_decay: cfg.weight_decay,
            },
            params,
        );
        Learner {
            dims,
            device,
            mixer_kind: cfg.mixer,
            gamma: cfg.gamma,
            double_q: cfg.double_q,
            td_lambda: cfg.td_lambda,
            grad_clip: cfg.grad_norm_clip,
            cgrpa: cfg.cgrpa.clone(),
            threads: cfg.learner_threads.max(1),
            compute: Compute::choose(cfg, device),
            agent_vs,
            agent,
            mixer_vs,
            mixer,
            target_agent_vs,
            target_agent,
            target_mixer_vs,
            target_mixer,
            policy,
            optimizer,
        }
    }

    /// Hard copy of the online networks into the targets.
    pub fn update_targets(&mut self) {
        self.target_agent_vs
            .copy(&self.agent_vs)
            .expect("same architecture");
        self.target_mixer_vs
            .copy(&self.mixer_vs)
            .expect("same architecture");
    }

    fn spec(&self) -> LossSpec {
        LossSpec {
            dims: self.dims,
            gamma: self.gamma,
            double_q: self.double_q,
            td_lambda: self.td_lambda,
            cgrpa: self.cgrpa.clone(),
            compute: self.compute,
        }
    }

    fn nets(&self) -> Nets<'_> {
        Nets {
            agent: &self.agent,
            mixer: self.mixer.as_ref(),
            target_agent: &self.target_agent,
            target_mixer: self.target_mixer.as_ref(),
            policy: self.policy.as_ref(),
        }
    }

    fn shared_nets(&self) -> SharedNets {
        SharedNets {
            agent: self.agent.share(),
            mixer: self.mixer.as_ref().map(Mixer::share),
            target_agent: self.target_agent.share(),
            target_mixer: self.target_mixer.as_ref().map(Mixer::share),
            policy: self.policy.as_ref().map(AgentNet::share),
        }
    }

    /// The loss of a batch and its statistics (no gradient step), built from libtorch's
    /// ops end to end (the unfused path), so that its backward reaches every tensor it
    /// was built from, the batch's inputs included.
    pub fn loss(&self, bt: &BatchTensors) -> (Tensor, TrainStats) {
        let norms = Norms::of(bt, self.mixer_kind);
        let spec = LossSpec {
            compute: Compute::Torch,
            ..self.spec()
        };
        let (loss, stats, _) = loss_on(&spec, &self.nets(), bt, &norms);
        (loss, stats.finish())
    }

    /// One gradient step. A non-finite loss or gradient is an error and leaves the
    /// weights untouched.
    ///
    /// With `learner_threads = 2` the batch is cut in two halves whose losses (each
    /// normalised by the whole batch's counts) are built and backpropagated on two
    /// threads at once; their gradients add into the same parameters, and since that
    /// sum has two terms the result does not depend on which thread finishes first.
    pub fn train(&mut self, batch: &Batch) -> Result<TrainStats> {
        let bt = BatchTensors::new(batch, &self.dims, self.device);
        let norms = Norms::of(&bt, self.mixer_kind);
        let spec = self.spec();
        self.optimizer.zero_grad();
        let b = bt.reward.size()[0];
        let (parts, fused_grads) = if self.threads >= 2 && b >= 2 {
            let (first, second) = bt.split(b / 2);
            let shared = self.shared_nets();
            let worker_spec = spec.clone();
            let nets = self.nets();
            // The worker takes this thread's kernel path (a test's `simd::with` too).
            let path = crate::train::kernels::simd::active();
            std::thread::scope(|scope| {
                let worker = scope.spawn(move || {
                    crate::train::kernels::simd::with(path, || {
                        backward_on(&worker_spec, &shared.nets(), &second, &norms)
                    })
                });
                let (stats, grads) = backward_on(&spec, &nets, &first, &norms);
                let (other, other_grads) =
                    worker.join().expect("the learner's second thread panicked");
                (stats + other, grads.plus(other_grads))
            })
        } else {
            backward_on(&spec, &self.nets(), &bt, &norms)
        };
        if let Some(grads) = fused_grads.agent {
            self.agent.accumulate_grads(&grads);
        }
        if let (Some(policy), Some(grads)) = (&self.policy, fused_grads.policy) {
            policy.accumulate_grads(&grads);
        }
        let mut stats = parts.finish();
        if !stats.loss.is_finite() {
            bail!(
                "the loss is {} (not finite): stopping before the update",
                stats.loss
            );
        }
        stats.grad_norm = self.optimizer.clip_grad_norm(self.grad_clip);
        if !stats.grad_norm.is_finite() {
            bail!(
                "the gradient norm is {} (not finite): stopping before the update",
                stats.grad_norm
            );
        }
        self.optimizer.step();
        Ok(stats)
    }
}

/// The batch's agent inputs for the fused kernel, each episode cut after its last real
/// step and the bootstrap step that follows it (L + 1 of the T + 1 steps): the cells
/// after those are masked out of every loss term, so computing them only costs time.
/// Without `packed`, every episode runs all T + 1 steps (the padded layout).
fn packed_inputs(bt: &BatchTensors, packed: bool) -> PackedInputs {
    if !packed {
        return PackedInputs::new(&bt.inputs, None);
    }
    let real = tensor_data(&bt.filled.sum_dim_intlist(1, false, Kind::Float));
    let steps: Vec<usize> = real.iter().map(|&l| l as usize + 1).collect();
    PackedInputs::new(&bt.inputs, Some(&steps))
}

/// The TD mask [B, T]: real steps, and not past a termination (pymarl's
/// `mask[:, 1:] *= 1 - terminated[:, :-1]`).
fn td_mask(bt: &BatchTensors) -> Tensor {
    let t = bt.reward.size()[1];
    let mask = bt.filled.shallow_clone();
    if t > 1 {
        let tail = mask.narrow(1, 1, t - 1) * (1.0 - bt.terminated.narrow(1, 0, t - 1));
        Tensor::cat(&[mask.narrow(1, 0, 1), tail], 1)
    } else {
        mask
    }
}

/// The whole batch's counts that normalise the loss terms (so a batch split in parts
/// gives the same loss as the whole): valid TD cells, valid steps, alive-agent cells.
#[derive(Debug, Clone, Copy)]
pub struct Norms {
    valid: f64,
    steps: f64,
    cells: f64,
}

impl Norms {
    pub fn of(bt: &BatchTensors, mixer: MixerKind) -> Norms {
        tch::no_grad(|| {
            let mask = td_mask(bt);
            let t = mask.size()[1];
            let steps = mask.sum(Kind::Float).double_value(&[]);
            let n = bt.avail.size()[2] as f64;
            let alive = bt.avail.narrow(1, 0, t).select(3, 1);
            let cells = (alive * mask.unsqueeze(-1))
                .sum(Kind::Float)
                .double_value(&[]);
            let valid = if mixer == MixerKind::None {
                steps * n
            } else {
                steps
            };
            Norms {
                valid: valid.max(1.0),
                steps: steps.max(1.0),
                cells: cells.max(1.0),
            }
        })
    }
}

/// What a loss needs besides the networks (plain data: it crosses threads).
#[derive(Debug, Clone)]
struct LossSpec {
    dims: Dims,
    gamma: f64,
    double_q: bool,
    td_lambda: Option<f64>,
    cgrpa: CgrpaConfig,
    compute: Compute,
}

/// The four networks of a loss.
struct Nets<'a> {
    agent: &'a AgentNet,
    mixer: Option<&'a Mixer>,
    target_agent: &'a AgentNet,
    target_mixer: Option<&'a Mixer>,
    policy: Option<&'a AgentNet>,
}

/// Handles on the learner's networks (shared weights) that can move to a thread.
struct SharedNets {
    agent: AgentNet,
    mixer: Option<Mixer>,
    policy: Option<AgentNet>,
    target_agent: AgentNet,
    target_mixer: Option<Mixer>,
}

impl SharedNets {
    fn nets(&self) -> Nets<'_> {
        Nets {
            agent: &self.agent,
            mixer: self.mixer.as_ref(),
            target_agent: &self.target_agent,
            target_mixer: self.target_mixer.as_ref(),
            policy: self.policy.as_ref(),
        }
    }
}

/// Statistics that add up over the parts of a split batch.
#[derive(Debug, Clone, Copy, Default)]
struct PartStats {
    loss: f64,
    td_loss: f64,
    td_error_abs: f64,
    q_taken_mean: f64,
    target_mean: f64,
    adv_mean: f64,
    adv_sq_mean: f64,
    kl_mean: f64,
}

impl std::ops::Add for PartStats {
    type Output = PartStats;
    fn add(self, o: PartStats) -> PartStats {
        PartStats {
            loss: self.loss + o.loss,
            td_loss: self.td_loss + o.td_loss,
            td_error_abs: self.td_error_abs + o.td_error_abs,
            q_taken_mean: self.q_taken_mean + o.q_taken_mean,
            target_mean: self.target_mean + o.target_mean,
            adv_mean: self.adv_mean + o.adv_mean,
            adv_sq_mean: self.adv_sq_mean + o.adv_sq_mean,
            kl_mean: self.kl_mean + o.kl_mean,
        }
    }
}

impl PartStats {
    fn finish(self) -> TrainStats {
        TrainStats {
            loss: self.loss,
            td_loss: self.td_loss,
            grad_norm: 0.0,
            td_error_abs: self.td_error_abs,
            q_taken_mean: self.q_taken_mean,
            target_mean: self.target_mean,
            adv_mean: self.adv_mean,
            adv_std: (self.adv_sq_mean - self.adv_mean * self.adv_mean)
                .max(0.0)
                .sqrt(),
            kl_mean: self.kl_mean,
            td_fraction: if self.loss.abs() > 0.0 {
                self.td_loss / self.loss
            } else {
                1.0
            },
        }
    }
}

/// The gradients the fused agent kernel computes as data, for the caller to add to the
/// parameters: the agent network's, and CGRPA's policy network's where it has one.
#[derive(Default)]
struct FusedGrads {
    agent: Option<AgentParams>,
    policy: Option<AgentParams>,
}

impl FusedGrads {
    /// This part's gradients + the other part's, in that order: deterministic.
    fn plus(self, other: FusedGrads) -> FusedGrads {
        let sum = |a: Option<AgentParams>, b: Option<AgentParams>| match (a, b) {
            (Some(a), Some(b)) => Some(a.plus(&b)),
            (a, b) => a.or(b),
        };
        FusedGrads {
            agent: sum(self.agent, other.agent),
            policy: sum(self.policy, other.policy),
        }
    }
}

/// `loss_on`, then its gradients into the parameters unless the loss is not finite (the
/// caller refuses the step then). With the fused agent kernel the networks' gradients
/// come back as data (the caller adds the parts' sum to the parameters).
fn backward_on(
    spec: &LossSpec,
    nets: &Nets,
    bt: &BatchTensors,
    norms: &Norms,
) -> (PartStats, FusedGrads) {
    let (loss, stats, traces) = loss_on(spec, nets, bt, norms);
    if !stats.loss.is_finite() {
        return (stats, FusedGrads::default());
    }
    loss.backward();
    // CGRPA's kernel first: its gradient of the utilities reaches the agent's Q.
    if let Some(cgrpa) = &traces.cgrpa {
        cgrpa.backward();
    }
    let grads = FusedGrads {
        agent: traces.agent.map(|t| t.backward()),
        policy: traces.policy.map(|t| t.backward()),
    };
    (stats, grads)
}

/// The fused kernels' records of a loss, for the backward passes that follow libtorch's.
#[derive(Default)]
struct Traces {
    agent: Option<AgentTrace>,
    /// CGRPA's policy network, where it has one (the same kernel as the agent's).
    policy: Option<AgentTrace>,
    cgrpa: Option<CgrpaTrace>,
}

/// One batch's tensors as the loss reads them: steps 0..T of the episodes (T + 1 with the
/// bootstrap step), flattened to N = B x T rows where CGRPA and the mixers want them.
struct Steps {
    b: i64,
    t: i64,
    n: i64,
    na: i64,
    /// The online agents' utilities at every step, the bootstrap one included [B, T+1, n, A].
    mac_out: Tensor,
    q_now: Tensor,
    avail_now: Tensor,
    avail_next: Tensor,
    /// Q_i(u_i) of the actions taken [B, T, n].
    chosen: Tensor,
    states_now: Tensor,
    states_next: Tensor,
    /// Steps that count in the TD loss [B, T].
    mask: Tensor,
    /// CGRPA's policy network's logits at every step [B, T+1, n, A], where it has one.
    policy_out: Option<Tensor>,
}

impl Steps {
    fn new(
        bt: &BatchTensors,
        n: i64,
        na: i64,
        mac_out: Tensor,
        policy_out: Option<Tensor>,
    ) -> Steps {
        let size = bt.reward.size();
        let (b, t) = (size[0], size[1]);
        let q_now = mac_out.narrow(1, 0, t);
        let chosen = q_now
            .gather(3, &bt.actions.unsqueeze(3), false)
            .squeeze_dim(3);
        Steps {
            b,
            t,
            n,
            na,
            avail_now: bt.avail.narrow(1, 0, t),
            avail_next: bt.avail.narrow(1, 1, t),
            chosen,
            states_now: bt.state.narrow(1, 0, t),
            states_next: bt.state.narrow(1, 1, t),
            mask: td_mask(bt),
            q_now,
            mac_out,
            policy_out,
        }
    }

    fn nb(&self) -> i64 {
        self.b * self.t
    }

    /// [B, T, n, last] -> [N, n, last].
    fn flat(&self, x: &Tensor, last: i64) -> Tensor {
        x.reshape([self.nb(), self.n, last])
    }
}

/// How a loss computes its two costly parts, the agents' utilities over every step and
/// CGRPA's paper terms: libtorch's ops (any device; their backward reaches every input)
/// or the fused CPU kernels (their own backward passes, joined to libtorch's autograd by
/// cuts, `fused_cgrpa`). Chosen once, when the learner is built; the loss below reads
/// the same on both.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Compute {
    Torch,
    /// `packed`: each episode cut after its last real step (else the padded layout).
    Fused {
        packed: bool,
    },
}

impl Compute {
    /// The fused kernels where the config asks for them and the tensors are on the CPU.
    fn choose(cfg: &LearnerConfig, device: Device) -> Compute {
        // Algorithm 2's split routes each term's gradient to one network, which the
        // fused CGRPA kernel does not: it runs on libtorch's ops. A policy network runs on
        // the fused agent kernel as Q does, and CGRPA's kernel reads its logits.
        let split = cfg.cgrpa.losses == CgrpaLosses::Split;
        if cfg.fused_kernels && device == Device::Cpu && !split {
            Compute::Fused {
                packed: cfg.packed_sequences,
            }
        } else {
            Compute::Torch
        }
    }

    /// The agent network's inputs as this path reads them (the fused kernel's packed
    /// copy, made once per loss for the online and the target network).
    fn agent_inputs(self, bt: &BatchTensors) -> Option<PackedInputs> {
        match self {
            Compute::Torch => None,
            Compute::Fused { packed } => Some(packed_inputs(bt, packed)),
        }
    }

    /// CGRPA's paper terms on the online side (utilities `chosen` [N, n]) and the
    /// mixing to build Q_tot with; the fused path also gives the chosen utilities to
    /// build it on (its cut leaves). The kernel runs on QMIX's weights.
    fn cgrpa_online(
        self,
        cfg: &CgrpaConfig,
        mixing: Mixing,
        at: CgrpaInputs,
        chosen: &Tensor,
        trace: &mut Option<CgrpaTrace>,
    ) -> (Mixing, Option<Tensor>, CgrpaTerms) {
        match (self, mixing) {
            (Compute::Fused { .. }, Mixing::Qmix(weights)) => {
                let on = fused_cgrpa::online(cfg, &weights, at.scores(), at.avail, at.actions);
                *trace = Some(on.trace);
                (Mixing::Qmix(on.weights), Some(on.chosen), on.terms)
            }
            (_, mixing) => {
                let terms = cgrpa_paper(cfg, &mixing, at.q_all, at.logits, at.avail, chosen).0;
                (mixing, None, terms)
            }
        }
    }

    /// CGRPA's paper advantage on the target side (no gradients) at the inputs' actions
    /// (the argmax), whose utilities are `chosen` [N, n].
    fn cgrpa_target(
        self,
        cfg: &CgrpaConfig,
        mixing: &Mixing,
        at: CgrpaInputs,
        chosen: &Tensor,
    ) -> Tensor {
        match (self, mixing) {
            (Compute::Fused { .. }, Mixing::Qmix(weights)) => {
                fused_cgrpa::target_advantage(cfg, weights, at.scores(), at.avail, at.actions)
            }
            _ => {
                cgrpa_paper(cfg, mixing, at.q_all, at.logits, at.avail, chosen)
                    .0
                    .advantage
            }
        }
    }
}

/// One side of a loss as CGRPA reads it, over N = B x T states: every utility
/// [N, n, A], the available actions [N, n, A] and the actions it scores [N, n].
#[derive(Clone, Copy)]
struct CgrpaInputs<'a> {
    q_all: &'a Tensor,
    /// The policy network's logits [N, n, A] where pi_i is one.
    logits: Option<&'a Tensor>,
    avail: &'a Tensor,
    actions: &'a Tensor,
}

impl CgrpaInputs<'_> {
    fn scores(&self) -> fused_cgrpa::Scores<'_> {
        fused_cgrpa::Scores {
            q_all: self.q_all,
            logits: self.logits,
        }
    }
}

/// The agents' utilities for every step [B, T+1, n, A]: the fused kernel on its packed
/// inputs (its trace kept for the backward pass where asked), else libtorch's ops.
fn agent_utilities(
    agent: &AgentNet,
    bt: &BatchTensors,
    packed: Option<&PackedInputs>,
    trace: Option<&mut Option<AgentTrace>>,
) -> Tensor {
    match packed {
        Some(packed) => {
            let (q, t) = agent.forward_seq_fused(packed, trace.is_some());
            if let Some(slot) = trace {
                *slot = t;
            }
            q
        }
        None => agent.forward_seq(&bt.inputs),
    }
}

/// Whether CGRPA's advantage enters the utilities: not with IQL, which has no mixer.
fn cgrpa_runs(spec: &LossSpec, nets: &Nets) -> bool {
    spec.cgrpa.variant != CgrpaVariant::Off && nets.mixer.is_some()
}

/// Q_tot of the actions taken [B, T], with CGRPA's advantage infused into the utilities
/// (Q~_i = Q_i + lambda A_i) where it runs, and CGRPA's terms for the loss.
fn online_q_tot(
    spec: &LossSpec,
    nets: &Nets,
    bt: &BatchTensors,
    s: &Steps,
    cgrpa_trace: &mut Option<CgrpaTrace>,
) -> (Tensor, Option<CgrpaTerms>) {
    let (b, t, n, na, nb) = (s.b, s.t, s.n, s.na, s.nb());
    // IQL: each agent's utility is its own value.
    let Some(mixer) = nets.mixer else {
        return (s.chosen.shallow_clone(), None);
    };
    let mixing = mixer.mixing(&s.states_now.reshape([nb, -1]));
    // A fresh view of Q_i(u_i) [N, n] at each use, as libtorch's autograd has always
    // summed its gradients (one node per use keeps the sums' order, bit for bit).
    let chosen = || s.chosen.reshape([nb, n]);
    let q_tot = |mixing: &Mixing, utilities: &Tensor| {
        mixing.apply(&utilities.view([nb, 1, n])).view([b, t])
    };
    if !cgrpa_runs(spec, nets) {
        return (q_tot(&mixing, &chosen()), None);
    }
    let (q_all, avail) = (s.flat(&s.q_now, na), s.flat(&s.avail_now, na));
    let logits = s
        .policy_out
        .as_ref()
        .map(|p| s.flat(&p.narrow(1, 0, t), na));
    let actions = bt.actions.reshape([nb, n]);
    let (mixing, chosen, advantage, terms) =
        if spec.cgrpa.losses == CgrpaLosses::Split && spec.cgrpa.variant == CgrpaVariant::Paper {
            // Algorithm 2: Q_tot (and so the TD loss) from the utilities detached, which
            // trains the mixer alone; the policy terms from the attached ones, which train
            // the agents alone (they do not read the mixer but through A, which the policy
            // gradient detaches).
            let chosen_td = chosen().detach();
            let logits = logits.as_ref();
            let td = cgrpa_paper(
                &spec.cgrpa,
                &mixing,
                &q_all.detach(),
                logits,
                &avail,
                &chosen_td,
            )
            .0;
            let policy = cgrpa_paper(&spec.cgrpa, &mixing, &q_all, logits, &avail, &chosen()).0;
            (mixing, chosen_td, td.advantage, policy)
        } else {
            let (mixing, chosen_leaves, terms) = match spec.cgrpa.variant {
                CgrpaVariant::Paper => {
                    let at = CgrpaInputs {
                        q_all: &q_all,
                        logits: logits.as_ref(),
                        avail: &avail,
                        actions: &actions,
                    };
                    spec.compute
                        .cgrpa_online(&spec.cgrpa, mixing, at, &chosen(), cgrpa_trace)
                }
                _ => {
                    let terms = cgrpa_reference(&q_all, &avail, &actions, &chosen());
                    (mixing, None, terms)
                }
            };
            let advantage = terms.advantage.shallow_clone();
            (
                mixing,
                chosen_leaves.unwrap_or_else(chosen),
                advantage,
                terms,
            )
        };
    let adv = if spec.cgrpa.detach_advantage {
        advantage.detach()
    } else {
        advantage
    };
    let tilde = chosen + adv * spec.cgrpa.lambda;
    (q_tot(&mixing, &tilde), Some(terms))
}

/// The TD target's bootstrap values [B, T] (or [B, T, n] for IQL) from the target
/// networks: the double-Q argmax (or the target's own, as CGRPA's paper variant may ask),
/// then the target mixer over utilities that carry CGRPA's advantage too. No gradients.
fn target_values(
    spec: &LossSpec,
    nets: &Nets,
    bt: &BatchTensors,
    s: &Steps,
    packed: Option<&PackedInputs>,
) -> Tensor {
    let (b, t, n, na, nb) = (s.b, s.t, s.n, s.na, s.nb());
    let (mac_out, avail_next, states_next) = (&s.mac_out, &s.avail_next, &s.states_next);
    let use_cgrpa = cgrpa_runs(spec, nets);

    let target_out = agent_utilities(nets.target_agent, bt, packed, None);
    let tq_next = target_out
        .narrow(1, 1, t)
        .masked_fill(&avail_next.eq(0.0), NEG);
    let argmax_source =
        if spec.double_q && !(use_cgrpa && spec.cgrpa.target_argmax == TargetArgmax::Target) {
            mac_out
                .detach()
                .narrow(1, 1, t)
                .masked_fill(&avail_next.eq(0.0), NEG)
        } else {
            tq_next.shallow_clone()
        };
    let best = argmax_source.argmax(3, true);
    let tmax = tq_next.gather(3, &best, false).squeeze_dim(3); // [B, T, n]
    let Some(target_mixer) = nets.target_mixer else {
        return tmax;
    };
    let mixing = target_mixer.mixing(&states_next.reshape([nb, -1]));
    let mut utilities = tmax.reshape([nb, n]);
    if use_cgrpa && spec.cgrpa.variant == CgrpaVariant::Paper {
        // The policy at the next states is the online network's (a policy has no
        // target copy: it bootstraps nothing).
        let logits = s
            .policy_out
            .as_ref()
            .map(|p| s.flat(&p.detach().narrow(1, 1, t), na));
        let at = CgrpaInputs {
            q_all: &s.flat(&target_out.narrow(1, 1, t), na),
            logits: logits.as_ref(),
            avail: &s.flat(avail_next, na),
            actions: &best.reshape([nb, n]),
        };
        let advantage = spec
            .compute
            .cgrpa_target(&spec.cgrpa, &mixing, at, &utilities);
        utilities = &utilities + advantage * spec.cgrpa.lambda;
    }
    mixing.apply(&utilities.view([nb, 1, n])).view([b, t])
}

/// The loss of (part of) a batch and its additive statistics, normalised by the whole
/// batch's counts (`norms`) so that the parts of a split batch add up to the whole. In
/// order: the agents' utilities, Q_tot of the actions taken (CGRPA infused), the TD
/// target from the target networks, the TD loss, CGRPA's KL and policy-gradient terms.
fn loss_on(
    spec: &LossSpec,
    nets: &Nets,
    bt: &BatchTensors,
    norms: &Norms,
) -> (Tensor, PartStats, Traces) {
    let (n, na) = (spec.dims.n_agents as i64, spec.dims.n_actions as i64);
    let mut traces = Traces::default();
    let packed = spec.compute.agent_inputs(bt);
    let mac_out = agent_utilities(nets.agent, bt, packed.as_ref(), Some(&mut traces.agent));
    let policy_out = nets
        .policy
        .map(|p| agent_utilities(p, bt, packed.as_ref(), Some(&mut traces.policy)));
    let s = Steps::new(bt, n, na, mac_out, policy_out);
    let (q_tot, cg) = online_q_tot(spec, nets, bt, &s, &mut traces.cgrpa);
    let target = tch::no_grad(|| target_values(spec, nets, bt, &s, packed.as_ref()));
    let (b, t, nb) = (s.b, s.t, s.nb());
    let mask = &s.mask;
    let mut stats = PartStats::default();

    let (reward, term, m) = if nets.mixer.is_none() {
        (
            bt.reward.unsqueeze(-1),
            bt.terminated.unsqueeze(-1),
            mask.unsqueeze(-1).expand([b, t, n], false),
        )
    } else {
        (
            bt.reward.shallow_clone(),
            bt.terminated.shallow_clone(),
            mask.shallow_clone(),
        )
    };
    let y = match spec.td_lambda {
        None => &reward + (1.0 - &term) * &target * spec.gamma,
        Some(lam) => lambda_returns(&reward, &term, &bt.filled, &target, spec.gamma, lam),
    }
    .detach();
    let td = (&q_tot - &y) * &m;
    let td_loss = td.pow_tensor_scalar(2).sum(Kind::Float) / norms.valid;
    // Terms are added out of place: `+=` on a shallow clone would write into `td_loss`
    // too, and the statistics would then count the regulariser as TD loss.
    let mut loss = td_loss.shallow_clone();
    if let Some(terms) = &cg {
        let steps = mask.reshape([nb, 1]);
        let kl_term = (&terms.kl * &steps).sum(Kind::Float) / norms.steps;
        if spec.cgrpa.beta != 0.0 {
            loss = &loss + &kl_term * spec.cgrpa.beta;
        }
        if spec.cgrpa.pg_coef != 0.0
            && let Some(log_pi) = &terms.log_pi
        {
            let lp = log_pi
                .gather(2, &bt.actions.reshape([nb, n, 1]), false)
                .squeeze_dim(2);
            let pg = -(terms.advantage.detach() * lp * &terms.alive * &steps).sum(Kind::Float)
                / norms.cells;
            loss = &loss + pg * spec.cgrpa.pg_coef;
        }
        // Statistics only: no autograd bookkeeping.
        tch::no_grad(|| {
            let w = &terms.alive * &steps;
            let adv = terms.advantage.detach();
            let mean_of = |x: &Tensor| (x * &w).sum(Kind::Float).double_value(&[]) / norms.cells;
            stats.adv_mean = mean_of(&adv);
            stats.adv_sq_mean = mean_of(&adv.pow_tensor_scalar(2));
            stats.kl_mean = mean_of(&terms.kl.detach());
        });
    }
    stats.td_loss = td_loss.double_value(&[]);
    stats.loss = loss.double_value(&[]);
    tch::no_grad(|| {
        let (td, q_tot) = (td.detach(), q_tot.detach());
        let mean_of = |x: &Tensor| x.sum(Kind::Float).double_value(&[]) / norms.valid;
        stats.td_error_abs = mean_of(&td.abs());
        stats.q_taken_mean = mean_of(&(&q_tot * &m));
        stats.target_mean = mean_of(&(&y * &m));
    });
    (loss, stats, traces)
}

/// TD(lambda) returns (pymarl2's build_td_lambda_targets, with the bootstrap taken at
/// each episode's own last step): G_t = r_t + gamma (1 - term_t) ((1 - lambda) Q_{t+1} +
/// lambda G_{t+1}), where G_{t+1} is replaced by Q_{t+1} past an episode's end.
/// `target` is Q at t+1 for t = 0..T-1; all shapes [B, T] (or [B, T, n]).
pub fn lambda_returns(
    reward: &Tensor,
    term: &Tensor,
    filled: &Tensor,
    target: &Tensor,
    gamma: f64,
    lambda: f64,
) -> Tensor {
    let t = reward.size()[1];
    let filled = if reward.dim() == 3 && filled.dim() == 2 {
        filled.unsqueeze(-1)
    } else {
        filled.shallow_clone()
    };
    let mut next: Option<Tensor> = None;
    let mut out = Vec::with_capacity(t as usize);
    for s in (0..t).rev() {
        let q_next = target.select(1, s);
        let g_next = match &next {
            // Continue the return only where step s + 1 is real.
            Some(g) => {
                let real = filled.select(1, s + 1);
                g * &real + &q_next * (1.0 - &real)
            }
            None => q_next.shallow_clone(),
        };
        let bootstrap: Tensor = q_next.g_mul_scalar(1.0 - lambda) + g_next.g_mul_scalar(lambda);
        let g: Tensor = reward.select(1, s)
            + term.select(1, s).ones_like().g_sub(&term.select(1, s)) * bootstrap * gamma;
        out.push(g.shallow_clone());
        next = Some(g);
    }
    out.reverse();
    Tensor::stack(&out, 1)
}
