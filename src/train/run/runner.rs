//! Acting: epsilon-greedy episodes for training and greedy episodes for evaluation.

use crate::arena::{Env, StepResult};
use crate::train::kernels;
use crate::train::kernels::agent::{AgentParams, Transposed};
use crate::train::learn::buffer::{Dims, Episode, write_agent_inputs};
use crate::train::learn::nets::AgentNet;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// pymarl's linear epsilon schedule over env steps.
pub fn epsilon(start: f64, finish: f64, anneal: u64, t_env: u64) -> f64 {
    if anneal == 0 {
        return finish;
    }
    let f = (t_env as f64 / anneal as f64).min(1.0);
    start * (1.0 - f) + finish * f
}

/// Pick actions: with probability epsilon a uniform available action, else the argmax
/// of Q over available actions (first index on ties).
pub fn select_actions(
    q: &[f32],
    avail: &[u8],
    d: &Dims,
    eps: f64,
    rng: &mut impl Rng,
    out: &mut [usize],
) {
    let na = d.n_actions;
    for a in 0..d.n_agents {
        let av = &avail[a * na..(a + 1) * na];
        let qa = &q[a * na..(a + 1) * na];
        out[a] = if eps > 0.0 && rng.random::<f64>() < eps {
            let n = av.iter().filter(|&&v| v == 1).count();
            let k = rng.random_range(0..n);
            av.iter()
                .enumerate()
                .filter(|(_, v)| **v == 1)
                .nth(k)
                .map(|(i, _)| i)
                .unwrap_or(0)
        } else {
            let mut best = (usize::MAX, f32::NEG_INFINITY);
            for (i, (&v, &qv)) in av.iter().zip(qa).enumerate() {
                if v == 1 && (best.0 == usize::MAX || qv > best.1) {
                    best = (i, qv);
                }
            }
            best.0
        };
    }
}

/// Per-episode hidden state and scratch for acting. The agent network runs through the
/// fused kernel on a copy of its weights taken at each episode's first step (training
/// steps happen between episodes), so that an env step costs no libtorch call.
pub struct Actor {
    dims: Dims,
    hidden: Vec<f32>,
    hidden_dim: usize,
    /// The episode's copy of the weights and their transposes (`kernels::agent::Transposed`).
    params: Option<(AgentParams, Transposed)>,
    inputs: Vec<f32>,
    last: Vec<u16>,
    q: Vec<f32>,
    pub actions: Vec<usize>,
}

impl Actor {
    pub fn new(dims: Dims, hidden_dim: i64) -> Actor {
        Actor {
            dims,
            hidden: vec![0.0; dims.n_agents * hidden_dim as usize],
            hidden_dim: hidden_dim as usize,
            params: None,
            inputs: vec![0.0; dims.n_agents * dims.agent_input()],
            last: vec![0; dims.n_agents],
            q: vec![0.0; dims.n_agents * dims.n_actions],
            actions: vec![0; dims.n_agents],
        }
    }

    pub fn reset(&mut self) {
        self.hidden.fill(0.0);
        self.last.iter_mut().for_each(|a| *a = 0);
    }

    /// The utilities of the last `act` [n_agents * n_actions].
    pub fn q(&self) -> &[f32] {
        &self.q
    }

    /// Choose actions for the env's current observation (`first`: the episode's first
    /// step, which also takes a fresh copy of the network's weights).
    pub fn act(&mut self, net: &AgentNet, env: &Env, eps: f64, first: bool, rng: &mut impl Rng) {
        let d = self.dims;
        write_agent_inputs(
            &d,
            env.obs(),
            (!first).then_some(&self.last[..]),
            &mut self.inputs,
        );
        let shape = net.kernel_shape(d.agent_input());
        debug_assert_eq!(shape.hidden, self.hidden_dim);
        if first || self.params.is_none() {
            let params = net.kernel_params();
            let transposed = Transposed::of(&params, shape);
            self.params = Some((params, transposed));
        }
        let (params, transposed) = self.params.as_ref().expect("taken above");
        let (q, h, _) = kernels::agent::forward_with(
            shape,
            params,
            transposed,
            &[d.n_agents],
            &self.inputs,
            Some(&self.hidden),
            false,
        );
        self.hidden = h;
        self.q = q;
        select_actions(
            &self.q,
            env.avail_actions(),
            &d,
            eps,
            rng,
            &mut self.actions,
        );
        for (l, &a) in self.last.iter_mut().zip(&self.actions) {
            *l = a as u16;
        }
    }
}

/// The outcome of one episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    pub steps: u32,
    pub episode_return: f64,
    pub won: bool,
    pub dead_allies: usize,
    pub dead_enemies: usize,
    /// The episode limit ended it (the env's `truncated`), not the battle.
    #[serde(default)]
    pub truncated: bool,
}

impl EpisodeOutcome {
    /// The time limit ran out with both sides standing: a policy that stalls reads apart
    /// from one that loses the fight. Read from the env's truncation, not from who died:
    /// a battle lost with only Medivacs left (SMAC's rule) ends with agents alive.
    pub fn timed_out(&self) -> bool {
        self.truncated
    }
}

/// Run one episode (env already reset). Records it into `record` when given; calls
/// `on_step` after every env step (telemetry).
pub fn run_episode(
    env: &mut Env,
    net: &AgentNet,
    actor: &mut Actor,
    eps: f64,
    rng: &mut impl Rng,
    mut record: Option<&mut Episode>,
    mut on_step: impl FnMut(&Env, &StepResult),
) -> anyhow::Result<EpisodeOutcome> {
    actor.reset();
    let mut out = EpisodeOutcome::default();
    let mut first = true;
    loop {
        if let Some(ep) = record.as_deref_mut() {
            ep.push_obs(env.obs(), env.state(), env.avail_actions());
        }
        actor.act(net, env, eps, first, rng);
        first = false;
        let r = env.step(&actor.actions)?;
        out.episode_return += r.reward as f64;
        out.steps = r.episode_step;
        on_step(env, &r);
        if let Some(ep) = record.as_deref_mut() {
            ep.push_transition(&actor.actions, r.reward, r.terminated);
        }
        if r.done() {
            if let Some(ep) = record.as_deref_mut() {
                ep.push_obs(env.obs(), env.state(), env.avail_actions());
            }
            out.won = r.battle_won;
            out.dead_allies = r.dead_allies;
            out.dead_enemies = r.dead_enemies;
            out.truncated = r.truncated;
            return Ok(out);
        }
    }
}

/// An untrained agent network playing a map at epsilon 1 (uniform valid actions): the
/// battles a benchmark's played batches and a test of the env's outcomes need, without
/// a learner or a run around them.
pub struct RandomPlay {
    env: Env,
    pub info: crate::arena::EnvInfo,
    pub dims: Dims,
    net: AgentNet,
    actor: Actor,
    // The store the net's variables were made in, kept as long as the net.
    _vs: tch::nn::VarStore,
}

impl RandomPlay {
    /// The map's env at its default config, and a fresh 64-unit agent network drawn
    /// from `rng`.
    pub fn new(map: &str, rng: &mut rand_chacha::ChaCha8Rng) -> anyhow::Result<Self> {
        use crate::arena::{EnvConfig, maps::map_by_name};
        let env = Env::new(map_by_name(map)?, EnvConfig::default());
        let info = env.info();
        let dims = Dims::from_info(&info);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let net = AgentNet::new(
            &vs.root(),
            dims.agent_input() as i64,
            64,
            dims.n_actions as i64,
            rng,
        );
        Ok(RandomPlay {
            env,
            info,
            dims,
            net,
            actor: Actor::new(dims, 64),
            _vs: vs,
        })
    }

    /// One battle from `seed`'s start, recorded into `record` when given.
    pub fn episode(
        &mut self,
        seed: u64,
        rng: &mut impl Rng,
        record: Option<&mut Episode>,
    ) -> anyhow::Result<EpisodeOutcome> {
        self.env.reset(seed);
        run_episode(
            &mut self.env,
            &self.net,
            &mut self.actor,
            1.0,
            rng,
            record,
            |_, _| (),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn epsilon_anneals_linearly() {
        assert_eq!(epsilon(1.0, 0.05, 50_000, 0), 1.0);
        assert!((epsilon(1.0, 0.05, 50_000, 25_000) - 0.525).abs() < 1e-12);
        assert_eq!(epsilon(1.0, 0.05, 50_000, 80_000), 0.05);
    }

    #[test]
    fn greedy_respects_availability() {
        let d = Dims {
            n_agents: 2,
            n_actions: 3,
            obs: 1,
            state: 1,
        };
        let q = [5.0, 1.0, 2.0, 0.0, 9.0, 3.0];
        let avail = [0, 1, 1, 1, 0, 1];
        let mut out = [0; 2];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        select_actions(&q, &avail, &d, 0.0, &mut rng, &mut out);
        assert_eq!(out, [2, 2]);
        for _ in 0..100 {
            select_actions(&q, &avail, &d, 1.0, &mut rng, &mut out);
            assert!(avail[out[0]] == 1 && avail[3 + out[1]] == 1);
        }
    }

    /// MMM's battles are lost when only the Medivac is left (SMAC's rule), with an agent
    /// still alive: such a loss is no timeout, and only the limit's truncation is one.
    #[test]
    fn a_loss_with_only_the_medivac_left_is_no_timeout() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut play = RandomPlay::new("MMM", &mut rng).unwrap();
        let (info, d) = (play.info.clone(), play.dims);
        let (mut medivac_losses, mut timeouts) = (0, 0);
        for seed in 0..24 {
            let out = play.episode(seed, &mut rng, None).unwrap();
            let lost_standing = !out.won && out.dead_allies < d.n_agents;
            if out.timed_out() {
                timeouts += 1;
                assert_eq!(
                    out.steps, info.episode_limit,
                    "a timeout before the limit: {out:?}"
                );
                assert!(!out.won);
            } else if lost_standing {
                medivac_losses += 1;
                assert!(out.steps < info.episode_limit, "{out:?}");
            }
        }
        assert!(
            medivac_losses > 0,
            "no battle lost with the Medivac alive ({timeouts} timeouts)"
        );
    }
}
