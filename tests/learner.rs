//! The learner's mathematics: CGRPA's checks from the spec, TD(lambda), masks.

use clmarl::train::config::TrainConfig;
use clmarl::train::config::cgrpa::{CgrpaConfig, CgrpaVariant};
use clmarl::train::kernels::simd;
use clmarl::train::learn::learner::{
    BatchTensors, Learner, cgrpa_paper, cgrpa_reference, lambda_returns, policies_and_kl,
};
use clmarl::train::learn::mixers::{Mixer, QMixer};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

fn setup() {
    clmarl::train::learn::torch_env::ensure_configured();
}

fn mixer(seed: i64, state: i64, n: i64) -> (VarStore, Mixer) {
    use rand::SeedableRng;
    tch::manual_seed(seed);
    let vs = VarStore::new(Device::Cpu);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed as u64);
    let m = Mixer::Qmix(QMixer::new(&vs.root(), state, n, 8, 2, 16, &mut rng));
    (vs, m)
}

fn max_abs(t: &Tensor) -> f64 {
    t.abs().max().double_value(&[])
}

/// The largest element-wise difference of two parameter lists.
fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn cfg() -> CgrpaConfig {
    CgrpaConfig {
        variant: CgrpaVariant::Paper,
        ..CgrpaConfig::default()
    }
}

#[test]
fn identical_utilities_make_the_baseline_the_joint_value() {
    setup();
    let (_vs, m) = mixer(0, 5, 3);
    let (nb, n, na) = (4, 3, 6);
    // Each agent's utilities are equal across actions: Q_i(a) = c_i.
    let c = Tensor::randn([nb, n, 1], (Kind::Float, Device::Cpu));
    let q_all = c.expand([nb, n, na], false).contiguous();
    let avail = Tensor::ones([nb, n, na], (Kind::Float, Device::Cpu));
    let chosen = c.squeeze_dim(-1);
    let states = Tensor::randn([nb, 5], (Kind::Float, Device::Cpu));
    let (t, q_tot) = cgrpa_paper(&cfg(), &m.mixing(&states), &q_all, None, &avail, &chosen);
    let direct = m.forward(&chosen.unsqueeze(1), &states).squeeze_dim(1);
    assert!(
        max_abs(&(q_tot - direct)) < 1e-6,
        "the batched plain value is f(q, s)"
    );
    // B_i = f(q) so A_i = -alpha KL_i; the policies are uniform and identical: KL = 0.
    let expected = &t.kl * -cfg().alpha;
    assert!(max_abs(&(&t.advantage - expected)) < 1e-5);
    assert!(max_abs(&t.kl) < 1e-6);
}

#[test]
fn identical_policies_have_zero_kl_and_a_single_action_zero_advantage() {
    setup();
    let (_vs, m) = mixer(1, 4, 2);
    let (nb, n, na) = (3, 2, 5);
    let row = Tensor::randn([nb, 1, na], (Kind::Float, Device::Cpu));
    let q_all = row.expand([nb, n, na], false).contiguous();
    let avail = Tensor::ones([nb, n, na], (Kind::Float, Device::Cpu));
    let chosen = q_all.select(2, 1);
    let states = Tensor::randn([nb, 4], (Kind::Float, Device::Cpu));
    let (t, _) = cgrpa_paper(&cfg(), &m.mixing(&states), &q_all, None, &avail, &chosen);
    assert!(max_abs(&t.kl) < 1e-5, "identical policies: KL = 0");
    // Agent 0 has a single available action (stop), which it took.
    let av = Tensor::zeros([nb, n, na], (Kind::Float, Device::Cpu));
    let _ = av.select(1, 0).select(1, 1).fill_(1.0);
    let _ = av.select(1, 1).fill_(1.0);
    let q2 = Tensor::randn([nb, n, na], (Kind::Float, Device::Cpu));
    let chosen2 = Tensor::stack(
        &[q2.select(1, 0).select(1, 1), q2.select(1, 1).select(1, 3)],
        1,
    );
    let (t2, _) = cgrpa_paper(&cfg(), &m.mixing(&states), &q2, None, &av, &chosen2);
    let a0 = t2.advantage.select(1, 0);
    let kl0 = t2.kl.select(1, 0);
    assert!(
        max_abs(&(a0 + kl0 * cfg().alpha)) < 1e-5,
        "A_i = -alpha KL_i for a forced action"
    );
}

#[test]
fn batched_counterfactuals_equal_a_slow_loop() {
    setup();
    let (_vs, m) = mixer(2, 6, 3);
    let (nb, n, na) = (5, 3, 4);
    let q_all = Tensor::randn([nb, n, na], (Kind::Float, Device::Cpu));
    let avail = Tensor::ones([nb, n, na], (Kind::Float, Device::Cpu));
    let _ = avail.select(1, 2).select(1, 3).fill_(0.0);
    let chosen = q_all.select(2, 1);
    let states = Tensor::randn([nb, 6], (Kind::Float, Device::Cpu));
    // f(q, s) from the plain mixer, independent of the batched code.
    let q_tot = m.forward(&chosen.unsqueeze(1), &states).squeeze_dim(1);
    let c = CgrpaConfig {
        alpha: 0.0,
        ..cfg()
    };
    let (t, _) = cgrpa_paper(&c, &m.mixing(&states), &q_all, None, &avail, &chosen);
    let qa: Vec<f32> = Vec::try_from(q_all.reshape([-1])).unwrap();
    let av: Vec<f32> = Vec::try_from(avail.reshape([-1])).unwrap();
    let ch: Vec<f32> = Vec::try_from(chosen.reshape([-1])).unwrap();
    let qt: Vec<f32> = Vec::try_from(&q_tot).unwrap();
    let adv: Vec<f32> = Vec::try_from(t.advantage.reshape([-1])).unwrap();
    for b in 0..nb as usize {
        for i in 0..n as usize {
            // pi_i: softmax over available actions.
            let idx = |a: usize| (b * n as usize + i) * na as usize + a;
            let logits: Vec<f64> = (0..na as usize)
                .map(|a| {
                    if av[idx(a)] > 0.0 {
                        qa[idx(a)] as f64
                    } else {
                        f64::NEG_INFINITY
                    }
                })
                .collect();
            let mx = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let z: f64 = logits.iter().map(|l| (l - mx).exp()).sum();
            let mut baseline = 0.0;
            for a in 0..na as usize {
                let p = (logits[a] - mx).exp() / z;
                let mut qs: Vec<f32> = (0..n as usize).map(|j| ch[b * n as usize + j]).collect();
                qs[i] = qa[idx(a)];
                let f = m
                    .forward(
                        &Tensor::from_slice(&qs).view([1, 1, n]),
                        &states.narrow(0, b as i64, 1),
                    )
                    .double_value(&[0, 0]);
                baseline += p * f;
            }
            let expected = qt[b] as f64 - baseline;
            let got = adv[b * n as usize + i] as f64;
            assert!(
                (expected - got).abs() < 1e-4,
                "b {b} i {i}: {expected} vs {got}"
            );
        }
    }
}

/// The fused CGRPA terms (`fused_cgrpa`, the kernel joined to autograd by cuts) equal
/// the tensor version's values, and their gradients with respect to the utilities and
/// every mixer parameter, with unavailable actions and a dead agent.
#[test]
fn fused_cgrpa_terms_equal_the_tensor_version_and_its_gradients() {
    use clmarl::train::config::cgrpa::GroupPolicy;
    // Agent 1 may not take action 4, which the others may: the two group policies differ.
    // With pi_i a policy network's (`cgrpa.policy = "network"`), the kernel reads its
    // logits, and its gradients go to them (the KL's and log pi's) and to Q (A's).
    for group in [GroupPolicy::LivingMean, GroupPolicy::Available] {
        for network in [false, true] {
            fused_cgrpa_equals_the_tensor_version(group, network);
        }
    }
}

fn fused_cgrpa_equals_the_tensor_version(
    group: clmarl::train::config::cgrpa::GroupPolicy,
    network: bool,
) {
    use clmarl::train::learn::fused_cgrpa::{self, Scores};
    use clmarl::train::learn::mixers::Mixing;
    setup();
    let (vs, m) = mixer(4, 6, 3);
    let (nb, n, na) = (7, 3, 5);
    let states = Tensor::randn([nb, 6], (Kind::Float, Device::Cpu));
    let q_all = Tensor::randn([nb, n, na], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let avail = Tensor::ones([nb, n, na], (Kind::Float, Device::Cpu));
    let _ = avail.select(2, 0).fill_(0.0); // no-op is for the dead
    let _ = avail.select(1, 1).select(1, 4).fill_(0.0);
    let mut dead = avail.get(2).get(2);
    let _ = dead.fill_(0.0);
    let _ = dead.get(0).fill_(1.0);
    let actions = Tensor::from_slice(&[2i64, 3, 1]).repeat([nb]).view([nb, n]);
    let _ = actions.get(2).get(2).fill_(0);
    // A policy-gradient coefficient, so that the fused side keeps log pi for the loss.
    let c = CgrpaConfig {
        temperature: 0.8,
        alpha: 0.3,
        pg_coef: 0.5,
        group_policy: group,
        ..cfg()
    };
    let (up_a, up_k, up_lp) = (
        Tensor::randn([nb, n], (Kind::Float, Device::Cpu)),
        Tensor::randn([nb, n], (Kind::Float, Device::Cpu)),
        Tensor::randn([nb, n, na], (Kind::Float, Device::Cpu)) * &avail,
    );
    let logits = network
        .then(|| Tensor::randn([nb, n, na], (Kind::Float, Device::Cpu)).set_requires_grad(true));
    let scores = Scores {
        q_all: &q_all,
        logits: logits.as_ref(),
    };
    let mut params: Vec<Tensor> = vs.trainable_variables();
    params.extend(logits.iter().map(Tensor::shallow_clone));
    params.push(q_all.shallow_clone());
    // The loss: A, KL and log pi each weighted by a random upstream gradient.
    let upstream = |adv: &Tensor, kl: &Tensor, log_pi: &Tensor| {
        (adv * &up_a).sum(Kind::Float)
            + (kl * &up_k).sum(Kind::Float)
            + (log_pi * &up_lp).sum(Kind::Float)
    };
    let zero_grads = |ps: &[Tensor]| {
        for p in ps {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    };
    let take_grads =
        |ps: &[Tensor]| -> Vec<Tensor> { ps.iter().map(|p| p.grad().copy()).collect() };
    // Tensor version.
    zero_grads(&params);
    let Mixing::Qmix(w) = m.mixing(&states) else {
        unreachable!()
    };
    let chosen = q_all.gather(2, &actions.unsqueeze(2), false).squeeze_dim(2);
    let (t, _) = cgrpa_paper(
        &c,
        &Mixing::Qmix(w),
        &q_all,
        logits.as_ref(),
        &avail,
        &chosen,
    );
    upstream(&t.advantage, &t.kl, t.log_pi.as_ref().unwrap()).backward();
    let g_ref = take_grads(&params);
    // Fused.
    zero_grads(&params);
    let Mixing::Qmix(w) = m.mixing(&states) else {
        unreachable!()
    };
    let on = fused_cgrpa::online(&c, &w, scores, &avail, &actions);
    upstream(
        &on.terms.advantage,
        &on.terms.kl,
        on.terms.log_pi.as_ref().unwrap(),
    )
    .backward();
    on.trace.backward();
    let g_fused = take_grads(&params);
    assert!(
        max_abs(&(&on.terms.advantage - t.advantage.detach())) < 1e-5,
        "advantage"
    );
    assert!(max_abs(&(&on.terms.kl - t.kl.detach())) < 1e-5, "KL");
    let lp_gap = (on.terms.log_pi.as_ref().unwrap() - t.log_pi.unwrap().detach()) * &avail;
    assert!(max_abs(&lp_gap) < 1e-5, "log pi");
    // Without that term no loss reads log pi, and the fused side keeps none.
    let no_pg = CgrpaConfig { pg_coef: 0.0, ..c };
    let Mixing::Qmix(w) = m.mixing(&states) else {
        unreachable!()
    };
    assert!(
        fused_cgrpa::online(&no_pg, &w, scores, &avail, &actions)
            .terms
            .log_pi
            .is_none()
    );
    assert!(
        max_abs(&t.advantage.get(2).get(2)) == 0.0,
        "the dead agent has no advantage"
    );
    for (gf, gr) in g_fused.iter().zip(&g_ref) {
        // V cancels out of A (in both Q_tot and B): its parameters' gradients are
        // rounding noise, hence the floor.
        let scale = max_abs(gr).max(1e-2);
        assert!(
            max_abs(&(gf - gr)) / scale < 1e-4,
            "gradients differ: {} vs {}",
            max_abs(gf),
            max_abs(gr)
        );
    }
    assert!(
        max_abs(g_ref.last().unwrap()) > 1e-3,
        "q_all has a gradient"
    );
    if let Some(l) = &logits {
        assert!(max_abs(&l.grad()) > 1e-3, "the logits have a gradient");
        // The target side reads the same advantage.
        let Mixing::Qmix(w) = m.mixing(&states) else {
            unreachable!()
        };
        let target = fused_cgrpa::target_advantage(&c, &w, scores, &avail, &actions);
        assert!(
            max_abs(&(target - t.advantage.detach())) < 1e-5,
            "target side"
        );
    }
    // VDN: B_i = sum_j q_j + E_pi[Q_i] - q_i.
    let pi = q_all.softmax(-1, Kind::Float);
    let vdn = Mixing::Vdn;
    let b = vdn.counterfactual_baseline(&chosen, &q_all, &pi);
    let slow = chosen.sum_dim_intlist([-1i64].as_slice(), true, Kind::Float)
        + (&pi * &q_all).sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)
        - &chosen;
    assert!(max_abs(&(b - slow)) < 1e-6);
}

#[test]
fn reference_variant_is_the_cross_agent_mean_with_masks() {
    setup();
    // Q[N=1, n=3, A=3]; actions [2, 2, 0]; agent 2 is dead (only no-op available).
    let q = Tensor::from_slice(&[0.0f32, 1.0, 2.0, 0.5, 1.5, 3.0, 9.0, 9.0, 9.0]).view([1, 3, 3]);
    let avail =
        Tensor::from_slice(&[1.0f32, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]).view([1, 3, 3]);
    let actions = Tensor::from_slice(&[2i64, 2, 0]).view([1, 3]);
    let chosen = Tensor::from_slice(&[2.0f32, 3.0, 9.0]).view([1, 3]);
    let t = cgrpa_reference(&q, &avail, &actions, &chosen);
    let a: Vec<f32> = Vec::try_from(t.advantage.reshape([-1])).unwrap();
    // mean over alive agents 0, 1 of Q_j(2) = (2 + 3) / 2 = 2.5
    assert_eq!(a, vec![-0.5, 0.5, 0.0]);
}

/// Every agent and mixer parameter after one training step on `batch_for`'s batch.
fn params_after_one_step(
    cfg: &TrainConfig,
) -> (Vec<f64>, clmarl::train::learn::learner::TrainStats) {
    let (mut learner, batch) = batch_for(cfg);
    let stats = learner.train(&batch).unwrap();
    let flat: Vec<f64> = learner
        .agent_vs
        .trainable_variables()
        .iter()
        .chain(learner.mixer_vs.trainable_variables().iter())
        .flat_map(|p| Vec::<f32>::try_from(p.reshape([-1])).unwrap())
        .map(f64::from)
        .collect();
    (flat, stats)
}

/// A batch of four episodes of different lengths (23, 60, 37, 7 steps), not sorted by
/// length (the fused kernel packs them longest first and skips the steps after each
/// one's end); the three shorter ones end in a termination. Split in two halves, the
/// second half has no episode of the batch's full length.
fn batch_for(cfg: &TrainConfig) -> (Learner, clmarl::train::learn::buffer::Batch) {
    let limit = 60; // 3m's episode limit
    assert_eq!(cfg.map, "3m");
    let lengths = [23, 1, 2, limit, 5, 37, 7, limit];
    let (buf, _) =
        clmarl::train::learn::synthetic::synthetic_buffer_with_lengths(&cfg.map, &lengths).unwrap();
    tch::manual_seed(5);
    let learner = Learner::new(&cfg.learner(), buf.dims, Device::Cpu);
    let batch = buf.batch(&[0, 3, 5, 6]);
    (learner, batch)
}

#[test]
fn lambda_zero_cgrpa_equals_plain_qmix_bit_for_bit() {
    setup();
    let mut plain = TrainConfig::pymarl();
    plain.apply_method("qmix").unwrap();
    let mut cg = plain.clone();
    cg.cgrpa = CgrpaConfig {
        variant: CgrpaVariant::Paper,
        lambda: 0.0,
        beta: 0.0,
        pg_coef: 0.0,
        ..CgrpaConfig::default()
    };
    let (l1, batch) = batch_for(&plain);
    let (l2, _) = batch_for(&cg);
    let bt = BatchTensors::new(&batch, &l1.dims, Device::Cpu);
    let (a, _) = l1.loss(&bt);
    let (b, stats) = l2.loss(&bt);
    assert_eq!(a.double_value(&[]).to_bits(), b.double_value(&[]).to_bits());
    assert!(stats.kl_mean >= 0.0);
    // With lambda = 0 alone the KL regulariser still adds beta * KL.
    let mut cg2 = cg.clone();
    cg2.cgrpa.beta = 0.01;
    let (l3, _) = batch_for(&cg2);
    let (c, with_kl) = l3.loss(&bt);
    assert!(c.double_value(&[]) > a.double_value(&[]));
    // The statistics keep the two apart: the TD part is plain QMIX's loss, and the rest
    // is the regulariser (a share that `kl_share` reports per cycle).
    assert_eq!(with_kl.td_loss.to_bits(), a.double_value(&[]).to_bits());
    assert_eq!(with_kl.loss.to_bits(), c.double_value(&[]).to_bits());
    assert!(with_kl.td_fraction < 1.0, "{with_kl:?}");
}

/// Two threads on two halves of the batch take the same step as one thread on the whole
/// batch (up to float rounding), for QMIX with CGRPA, VDN and IQL, and give the same
/// result every time.
#[test]
fn a_split_batch_on_two_threads_takes_the_same_step() {
    setup();
    for method in ["qmix+cgrpa", "vdn", "iql"] {
        let mut cfg = TrainConfig::pymarl();
        cfg.apply_method(method).unwrap();
        let params_after = |threads: usize| {
            let mut c = cfg.clone();
            c.learner_threads = threads;
            params_after_one_step(&c)
        };
        let (one, s1) = params_after(1);
        let (two, s2) = params_after(2);
        let (again, s3) = params_after(2);
        assert_eq!(two, again, "{method}: two threads are deterministic");
        assert_eq!(s2.loss.to_bits(), s3.loss.to_bits());
        let moved = max_diff(&one, &two);
        assert!(moved < 1e-6, "{method}: parameters differ by {moved}");
        for (a, b, what) in [
            (s1.loss, s2.loss, "loss"),
            (s1.grad_norm, s2.grad_norm, "grad norm"),
            (s1.td_error_abs, s2.td_error_abs, "td error"),
            (s1.q_taken_mean, s2.q_taken_mean, "q taken"),
            (s1.adv_std, s2.adv_std, "adv std"),
        ] {
            assert!(
                (a - b).abs() <= 1e-5 * a.abs().max(1.0),
                "{method} {what}: {a} vs {b}"
            );
        }
    }
}

/// The gradient of the learner's loss with respect to the batch's agent inputs.
fn input_grad(learner: &Learner, bt: BatchTensors) -> Tensor {
    let inputs = bt.inputs.set_requires_grad(true);
    let bt = BatchTensors {
        inputs: inputs.shallow_clone(),
        ..bt
    };
    let (loss, _) = learner.loss(&bt);
    loss.backward();
    inputs.grad()
}

#[test]
fn gradients_are_finite_and_padding_gets_none() {
    setup();
    let mut cfg = TrainConfig::pymarl();
    cfg.apply_method("qmix+cgrpa").unwrap();
    let (mut learner, batch) = batch_for(&cfg);
    let bt = BatchTensors::new(&batch, &learner.dims, Device::Cpu);
    let g = input_grad(&learner, bt);
    assert!(bool::try_from(g.isfinite().all()).unwrap());
    let stats = learner.train(&batch).unwrap();
    assert!(stats.grad_norm.is_finite() && stats.loss.is_finite());
    // A batch with one real step and padding: the padded steps' inputs get zero gradient.
    let (buf, _) = clmarl::train::learn::synthetic::synthetic_buffer("3m", 1).unwrap();
    let mut short = buf.batch(&[0]);
    for v in short.filled.iter_mut().skip(1) {
        *v = 0.0;
    }
    let bt = BatchTensors::new(&short, &learner.dims, Device::Cpu);
    let g_short = input_grad(&learner, bt);
    // Step 0 and its bootstrap step 1 matter; steps >= 3 cannot.
    let late = g_short.narrow(1, 3, short.t as i64 - 2);
    assert_eq!(max_abs(&late), 0.0);
}

#[test]
fn td_lambda_by_hand() {
    setup();
    // One episode of 3 steps, rewards 1, 0, 2, terminated at the end; Q(s_{t+1}) = 4, 5, 6.
    let r = Tensor::from_slice(&[1.0f32, 0.0, 2.0]).view([1, 3]);
    let term = Tensor::from_slice(&[0.0f32, 0.0, 1.0]).view([1, 3]);
    let filled = Tensor::ones([1, 3], (Kind::Float, Device::Cpu));
    let q = Tensor::from_slice(&[4.0f32, 5.0, 6.0]).view([1, 3]);
    let (g, l) = (0.9, 0.5);
    let out: Vec<f32> =
        Vec::try_from(lambda_returns(&r, &term, &filled, &q, g, l).reshape([-1])).unwrap();
    let g2 = 2.0;
    let g1 = 0.0 + g * ((1.0 - l) * 5.0 + l * g2);
    let g0 = 1.0 + g * ((1.0 - l) * 4.0 + l * g1);
    for (a, b) in out.iter().zip([g0, g1, g2]) {
        assert!((*a as f64 - b).abs() < 1e-5, "{out:?}");
    }
    // lambda = 0 is one-step TD.
    let one: Vec<f32> =
        Vec::try_from(lambda_returns(&r, &term, &filled, &q, g, 0.0).reshape([-1])).unwrap();
    assert_eq!(one, vec![1.0 + 0.9 * 4.0, 0.9 * 5.0, 2.0]);
}

/// The fused kernels (agent network, CGRPA) take the same training step as libtorch's
/// composed ops and autograd (the reference), for every mixer and CGRPA with its default
/// and with other coefficients (a policy-gradient term, a detached advantage, T != 1,
/// the target's own argmax, a policy network), QMIX with one hypernetwork layer, on one
/// and two threads.
#[test]
fn the_fused_kernels_take_the_same_step_as_libtorch() {
    use clmarl::train::config::cgrpa::TargetArgmax;
    setup();
    for method in [
        "qmix",
        "qmix+cgrpa",
        "cgrpa-options",
        "cgrpa-detached",
        "cgrpa-network",
        "cl-marl-ref",
        "qmix-one-hyper-layer",
        "vdn",
        "iql",
    ] {
        let mut cfg = TrainConfig::pymarl();
        if method == "qmix-one-hyper-layer" {
            // One hypernetwork layer (the reference code's mixer).
            cfg.apply_method("qmix").unwrap();
            cfg.hypernet_layers = 1;
        } else if method.starts_with("cgrpa-") {
            cfg.apply_method("qmix+cgrpa").unwrap();
            cfg.cgrpa.pg_coef = 0.5;
            cfg.cgrpa.temperature = 0.5;
            cfg.cgrpa.alpha = 0.3;
            cfg.cgrpa.beta = 0.1;
            cfg.cgrpa.target_argmax = TargetArgmax::Target;
            cfg.cgrpa.detach_advantage = method == "cgrpa-detached";
            if method == "cgrpa-network" {
                // pi_i as a network of its own: the fused agent kernel runs it too.
                cfg.cgrpa.policy = clmarl::train::config::cgrpa::PolicySource::Network;
            }
        } else {
            cfg.apply_method(method).unwrap();
        }
        for threads in [1, 2] {
            let run = |fused: bool| {
                let mut c = cfg.clone();
                c.learner_threads = threads;
                c.fused_kernels = fused;
                params_after_one_step(&c)
            };
            let (reference, s_ref) = run(false);
            for path in simd::available() {
                let (fused, s_fused) = simd::with(path, || run(true));
                let moved = max_diff(&reference, &fused);
                assert!(
                    moved < 1e-6,
                    "{method}, {threads} thread(s), {path} kernels: parameters differ by {moved}"
                );
                for (a, b, what) in [
                    (s_ref.loss, s_fused.loss, "loss"),
                    (s_ref.grad_norm, s_fused.grad_norm, "grad norm"),
                    (s_ref.q_taken_mean, s_fused.q_taken_mean, "q taken"),
                    (s_ref.target_mean, s_fused.target_mean, "target"),
                ] {
                    assert!(
                        (a - b).abs() <= 1e-5 * a.abs().max(1.0),
                        "{method}, {threads} thread(s), {path} kernels, {what}: libtorch {a}, fused {b}"
                    );
                }
                assert!(s_fused.grad_norm > 0.0);
            }
        }
    }
    skipped_paths_say_so();
}

/// The kernel paths this CPU cannot run are not tested here: say which.
fn skipped_paths_say_so() {
    for path in simd::Simd::ALL.into_iter().filter(|p| !p.available()) {
        eprintln!("note: the {path} kernels are not tested on this CPU (it lacks them)");
    }
}

/// Packing the sequences (the default) and the padded layout take the same training step
/// up to float rounding, with TD(lambda) too (whose returns read every step's target).
#[test]
fn packed_and_padded_sequences_take_the_same_step() {
    setup();
    for (method, td_lambda) in [("qmix", None), ("qmix+cgrpa", None), ("vdn", Some(0.6))] {
        let mut cfg = TrainConfig::pymarl();
        cfg.apply_method(method).unwrap();
        cfg.td_lambda = td_lambda;
        let run = |packed: bool| {
            let mut c = cfg.clone();
            c.packed_sequences = packed;
            params_after_one_step(&c)
        };
        let ((packed, s_packed), (padded, s_padded)) = (run(true), run(false));
        let moved = max_diff(&packed, &padded);
        assert!(moved < 1e-6, "{method}: parameters differ by {moved}");
        assert!((s_packed.loss - s_padded.loss).abs() <= 1e-6 * s_padded.loss.abs().max(1.0));
        assert!(s_packed.grad_norm > 0.0);
    }
}

/// The actor's fused single steps give libtorch's GRU-cell utilities step after step of
/// an episode (the hidden state carried by the actor), and pick the greedy action.
#[test]
fn acting_through_the_kernel_equals_the_libtorch_cell() {
    setup();
    for path in simd::available() {
        simd::with(path, acting_equals_the_libtorch_cell);
    }
    skipped_paths_say_so();
}

fn acting_equals_the_libtorch_cell() {
    use clmarl::arena::{Env, EnvConfig, map_by_name};
    use clmarl::train::learn::buffer::Dims;
    use clmarl::train::run::runner::Actor;
    use rand::SeedableRng;
    let mut env = Env::new(map_by_name("3m").unwrap(), EnvConfig::default());
    env.reset(3);
    let dims = Dims::from_info(&env.info());
    let learner = Learner::new(&TrainConfig::pymarl().learner(), dims, Device::Cpu);
    let mut actor = Actor::new(dims, 64);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let (n, d) = (dims.n_agents as i64, dims.agent_input() as i64);
    let mut h = Tensor::zeros([n, 64], (Kind::Float, Device::Cpu));
    let mut last: Option<Vec<u16>> = None;
    let mut inputs = vec![0f32; (n * d) as usize];
    for step in 0..8 {
        clmarl::train::learn::buffer::write_agent_inputs(
            &dims,
            env.obs(),
            last.as_deref(),
            &mut inputs,
        );
        actor.act(&learner.agent, &env, 0.0, step == 0, &mut rng);
        let (q, h2) = tch::no_grad(|| {
            learner
                .agent
                .step(&Tensor::from_slice(&inputs).view([n, d]), &h)
        });
        h = h2;
        let q: Vec<f32> = Vec::try_from(q.view([-1])).unwrap();
        let gap = q
            .iter()
            .zip(actor.q())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(gap < 1e-5, "step {step}: utilities differ by {gap}");
        let actions: Vec<usize> = actor.actions.clone();
        last = Some(actions.iter().map(|&a| a as u16).collect());
        if env.step(&actions).unwrap().terminated {
            break;
        }
    }
}

/// CGRPA's KL under SMAC's masks, on the smallest case that shows it: three living
/// marines with equal utilities everywhere, and an attack (on enemy 0) that only agent 0
/// is in range for. The group policy under-weights the attack against agent 0's own
/// policy, so agent 0 pays a KL for merely being able to attack, and the term's gradient
/// lowers its attack utility and raises its stop and moves: gradient descent on beta * KL
/// teaches it not to attack. (Numbers in docs/training.md, "CGRPA's KL under SMAC's action
/// masks".)
#[test]
fn the_kl_term_penalises_the_one_agent_that_can_attack() {
    setup();
    let (n, a) = (3i64, 8i64); // no-op, stop, 4 moves, attack enemy 0, attack enemy 1
    let mut avail = vec![0f32; (n * a) as usize];
    for i in 0..n as usize {
        for k in 1..6 {
            avail[i * a as usize + k] = 1.0;
        }
    }
    avail[6] = 1.0; // agent 0 may attack enemy 0
    let avail = Tensor::from_slice(&avail).view([1, n, a]);
    let q = Tensor::zeros([1, n, a], (Kind::Float, Device::Cpu)).set_requires_grad(true);
    let (_, pi, kl) = policies_and_kl(&cfg(), &q, &avail);
    let kl_of = |i: i64| kl.double_value(&[0, i]);
    // pi_0 is 1/6 on six actions, the group's attack weight (1/6)/3: KL_0 = 5/6 ln(15/17)
    // + 1/6 ln 3; the others' five actions carry pi_g renormalised to 1/5 each: KL = 0.
    let want = 5.0 / 6.0 * (15.0f64 / 17.0).ln() + (3.0f64).ln() / 6.0;
    assert!((kl_of(0) - want).abs() < 1e-4, "{} vs {want}", kl_of(0));
    assert!(kl_of(1).abs() < 1e-5 && kl_of(2).abs() < 1e-5);
    assert!((pi.double_value(&[0, 0, 6]) - 1.0 / 6.0).abs() < 1e-6);
    let beta = cfg().beta;
    (kl.sum(Kind::Float) * beta).backward();
    let g = q.grad();
    let attack = g.double_value(&[0, 0, 6]);
    let stop = g.double_value(&[0, 0, 1]);
    assert!(
        attack > 0.0,
        "descent lowers agent 0's attack utility: {attack}"
    );
    assert!(stop < 0.0, "and raises its stop: {stop}");
    for k in 2..6 {
        assert!(
            (g.double_value(&[0, 0, k]) - stop).abs() < 1e-9,
            "moves as stop"
        );
    }
    // The gradient on agent 0's utilities sums to zero (a softmax's), so the attack's
    // push down is five times each other action's push up.
    assert!((attack + 5.0 * stop).abs() < 1e-6, "{attack} {stop}");
    eprintln!(
        "KL_0 = {:.5}; d(beta KL)/dQ_0(attack) = {attack:.5}, /dQ_0(stop) = {stop:.5}",
        kl_of(0)
    );
}

/// The availability-aware group policy (`cgrpa.group_policy = "available"`) on the case
/// above: the attack only agent 0 may take is weighted by agent 0's own policy, and the
/// KL term's push against agent 0's attack utility shrinks to under a tenth.
#[test]
fn the_available_group_policy_all_but_stops_penalising_the_one_agent_that_can_attack() {
    use clmarl::train::config::cgrpa::GroupPolicy;
    setup();
    let (n, a) = (3i64, 8i64);
    let mut avail = vec![0f32; (n * a) as usize];
    for i in 0..n as usize {
        for k in 1..6 {
            avail[i * a as usize + k] = 1.0;
        }
    }
    avail[6] = 1.0;
    let avail = Tensor::from_slice(&avail).view([1, n, a]);
    let gradients = |group: GroupPolicy| {
        let q = Tensor::zeros([1, n, a], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let c = CgrpaConfig {
            group_policy: group,
            ..cfg()
        };
        let (_, _, kl) = policies_and_kl(&c, &q, &avail);
        let kl0 = kl.double_value(&[0, 0]);
        (kl.sum(Kind::Float) * c.beta).backward();
        let g = q.grad();
        (kl0, g.double_value(&[0, 0, 6]), g.double_value(&[0, 0, 1]))
    };
    let (kl_mean, attack_mean, _) = gradients(GroupPolicy::LivingMean);
    let (kl_avail, attack_avail, stop_avail) = gradients(GroupPolicy::Available);
    // pi_g: stop and moves (1/6 + 2/5) / 3 each, the attack 1/6 (agent 0's own);
    // renormalised on agent 0's six actions (total 10/9): 0.17 and 0.15, so KL_0 =
    // 5/6 ln(0.98039) + 1/6 ln(10/9).
    let (shared, own): (f64, f64) = ((1.0 / 6.0 + 0.4) / 3.0, 1.0 / 6.0);
    let total = 5.0 * shared + own;
    let want = 5.0 / 6.0 * ((1.0 / 6.0) / (shared / total)).ln()
        + 1.0 / 6.0 * ((1.0 / 6.0) / (own / total)).ln();
    assert!((kl_avail - want).abs() < 1e-5, "{kl_avail} vs {want}");
    assert!(kl_avail < kl_mean / 10.0, "{kl_avail} vs {kl_mean}");
    assert!(
        attack_mean > 0.0,
        "the living mean lowers the attack: {attack_mean}"
    );
    // What is left comes from renormalising pi_g on agent 0's actions (they sum to 10/9
    // before it): the attack's share falls from 1/6 to 0.15, so the push is smaller but
    // keeps its sign.
    assert!(
        attack_avail > 0.0 && attack_avail < attack_mean / 10.0,
        "the available mean pushes the attack down far less: {attack_avail} vs {attack_mean}"
    );
    assert!(
        (attack_avail + 5.0 * stop_avail).abs() < 1e-7,
        "a softmax's gradient sums to zero: {attack_avail} {stop_avail}"
    );
    eprintln!(
        "living mean: KL_0 {kl_mean:.5}, d/dQ_0(attack) {attack_mean:.5}; available: KL_0 \
         {kl_avail:.5}, d/dQ_0(attack) {attack_avail:.5}, d/dQ_0(stop) {stop_avail:.5}"
    );
}

fn qmix_cgrpa() -> TrainConfig {
    let mut base = TrainConfig::pymarl();
    base.apply_method("qmix+cgrpa").unwrap();
    base
}

/// A learner of `base` with `cgrpa`, after one loss's backward pass on a batch.
fn backward_with(base: &TrainConfig, cgrpa: CgrpaConfig) -> Learner {
    let mut cfg = base.clone();
    cfg.cgrpa = cgrpa;
    let (l, batch) = batch_for(&cfg);
    let bt = BatchTensors::new(&batch, &l.dims, Device::Cpu);
    let (loss, _) = l.loss(&bt);
    loss.backward();
    l
}

/// Every parameter's gradient by name, sorted (zeros where none reached it).
fn gradients_by_name(vs: &VarStore) -> Vec<(String, Vec<f64>)> {
    let mut v: Vec<_> = vs.variables().into_iter().collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v.into_iter()
        .map(|(name, t)| {
            let g = t.grad();
            let g = if g.defined() {
                Vec::<f64>::try_from(g.flatten(0, -1).to_kind(Kind::Double)).unwrap()
            } else {
                vec![0.0; t.numel()]
            };
            (name, g)
        })
        .collect()
}

/// Algorithm 2's split of the losses (`cgrpa.losses = "split"`): the TD loss reaches the
/// mixer alone (with no policy terms the agents get no gradient at all, and the mixer
/// the joint loss's), the policy loss the agents alone (it moves them, and no mixer
/// parameter, away from the joint loss's gradient).
#[test]
fn the_split_losses_train_the_mixer_by_td_and_the_agents_by_the_policy_loss() {
    use clmarl::train::config::cgrpa::CgrpaLosses;
    setup();
    let base = qmix_cgrpa();
    let grads = |cgrpa: CgrpaConfig| {
        let l = backward_with(&base, cgrpa);
        let of = |vs: &VarStore| -> Vec<f64> {
            gradients_by_name(vs)
                .into_iter()
                .flat_map(|(_, g)| g)
                .collect()
        };
        (of(&l.agent_vs), of(&l.mixer_vs))
    };
    let td_only = CgrpaConfig {
        beta: 0.0,
        pg_coef: 0.0,
        ..base.cgrpa.clone()
    };
    let (agents_joint, mixer_joint) = grads(td_only.clone());
    let (agents_split, mixer_split) = grads(CgrpaConfig {
        losses: CgrpaLosses::Split,
        ..td_only.clone()
    });
    assert!(
        agents_joint.iter().any(|g| g.abs() > 1e-6),
        "the joint TD loss trains the agents"
    );
    assert!(
        agents_split.iter().all(|&g| g == 0.0),
        "the split TD loss does not"
    );
    assert!(
        max_diff(&mixer_split, &mixer_joint) < 1e-6,
        "and trains the mixer as the joint one"
    );
    assert!(mixer_joint.iter().any(|g| g.abs() > 1e-6));
    // With the policy terms, the split agents move by them alone; the mixer still by TD.
    let with_policy = CgrpaConfig {
        beta: 0.1,
        pg_coef: 1.0,
        ..td_only
    };
    let (agents_pol, mixer_pol) = grads(CgrpaConfig {
        losses: CgrpaLosses::Split,
        ..with_policy.clone()
    });
    assert!(
        agents_pol.iter().any(|g| g.abs() > 1e-6),
        "the policy loss trains the agents"
    );
    assert!(
        max_diff(&mixer_pol, &mixer_joint) < 1e-6,
        "and not the mixer"
    );
    let (agents_joint_pol, _) = grads(with_policy);
    assert!(
        max_diff(&agents_pol, &agents_joint_pol) > 1e-6,
        "the split is not the joint loss"
    );
}

/// `cgrpa.policy = "network"`: pi_i is a network of its own (Algorithm 2's {Q_i, pi_i}).
/// The TD loss trains Q and never the policy network (it enters the advantage
/// detached); the KL and policy-gradient terms train the policy network and never Q, so
/// they cannot reorder Q's greedy action, as they do when pi_i is softmax(Q_i).
#[test]
fn a_policy_network_takes_the_policy_terms_and_q_none_of_them() {
    use clmarl::train::config::cgrpa::PolicySource;
    setup();
    let base = qmix_cgrpa();
    // Every agent-side parameter's gradient by name: (policy network's, Q's).
    let grads = |cgrpa: CgrpaConfig| {
        let l = backward_with(&base, cgrpa);
        let (mut policy, mut q) = (vec![], vec![]);
        for (name, g) in gradients_by_name(&l.agent_vs) {
            if name.starts_with("policy") {
                policy.extend(g);
            } else {
                q.extend(g);
            }
        }
        (policy, q)
    };
    let td_only = CgrpaConfig {
        beta: 0.0,
        pg_coef: 0.0,
        ..base.cgrpa.clone()
    };
    let with_policy = CgrpaConfig {
        beta: 0.1,
        pg_coef: 1.0,
        ..td_only.clone()
    };
    let network = |c: &CgrpaConfig| CgrpaConfig {
        policy: PolicySource::Network,
        ..c.clone()
    };
    let (policy_td, q_td) = grads(network(&td_only));
    assert!(
        !policy_td.is_empty(),
        "the agents' VarStore holds the policy network"
    );
    assert!(
        policy_td.iter().all(|&g| g == 0.0),
        "the TD loss does not train it"
    );
    assert!(q_td.iter().any(|g| g.abs() > 1e-6), "the TD loss trains Q");
    let (policy_pol, q_pol) = grads(network(&with_policy));
    assert!(
        policy_pol.iter().any(|g| g.abs() > 1e-6),
        "the KL and the policy gradient train the policy network"
    );
    assert!(
        max_diff(&q_pol, &q_td) < 1e-9,
        "and nothing of them reaches Q"
    );
    // Where pi_i is softmax(Q_i), the same terms move Q.
    let (none, q_soft_td) = grads(td_only);
    let (_, q_soft_pol) = grads(with_policy);
    assert!(none.is_empty(), "no policy network without the setting");
    assert!(max_diff(&q_soft_pol, &q_soft_td) > 1e-6);
}
