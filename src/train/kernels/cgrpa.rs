//! CGRPA's paper-variant terms for all agents and actions, forward and backward, fused
//! per (batch, step) row.
//!
//! Composed from libtorch ops, CGRPA adds some 160 small tensor ops (softmax, the group
//! policy, the KL term, the counterfactual baseline and their backward) to a QMIX step,
//! and on QMIX's sizes their dispatch cost more than their arithmetic (1.6-1.7x a QMIX
//! step on 3m). Here one pass per row computes, from the utilities Q [n, A], the
//! available actions, the chosen actions and the mixer's per-state weights:
//!
//! - pi_i = softmax(Q_i / T) over available actions, log pi_i;
//! - Q_tot = f(q) with q_i = Q_i(u_i), f(q) = elu(q W1 + b1) . w_final + V;
//! - B_i = sum_a pi_i(a) f(q with q_i := Q_i(a)) (QMIX's first layer is linear in q, so a
//!   variant only shifts the pre-activation: c + (Q_i(a) - q_i) W1_i);
//! - pi_g = mean of pi_i over alive agents, renormalised on each agent's available
//!   actions, and KL_i = KL(pi_i || pi_g) (masked as the learner's tensor version);
//! - A_i = Q_tot - B_i - alpha KL_i (zero for dead agents);
//!
//! and the backward pass turns the loss's gradients of (A, KL, log pi) into gradients of
//! Q and of the mixer's weights. Nothing of size n x |A| x embed is stored: the forward
//! pass keeps, per agent, the policy-weighted sums of elu and elu' over its variants
//! ([n, embed]) and each variant's dF/dd ([n, A]), which is all the backward pass needs
//! (B_i is linear in the variants' values), so the backward pass is O(n (A + embed)).
//! Dead agents (and so padded steps) get no variants at all (their A_i is zero), and a
//! variant with d = 0 (the chosen action, or a tie) reuses the row's elu(c).
//! `learner::cgrpa_paper` is the same computation in tensor ops (the reference the tests
//! compare against).
//!
//! Layout, row-major per row r: q, avail [n, A]; chosen [n] (action indices); w1 [n, E]
//! (|W1|); b1, wf [E] (|w_final|); v [1].

// Index loops over agents and actions mirror the equations (and the f64 reference in
// the tests) more plainly than zipped iterators.
#![allow(clippy::needless_range_loop)]

#[cfg(target_arch = "x86_64")]
use crate::train::kernels::fastmath::{Avx2Exp, Avx512Exp};
use crate::train::kernels::fastmath::{
    ExpLanes, LANES, PortableExp, elu_and_slope, elu_and_slope_from, fast_exp, fast_ln,
};
use crate::train::kernels::simd::{self, Simd};

/// Masked logits, as the tensor version's `masked_fill`.
const NEG: f32 = -9_999_999.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CgShape {
    pub rows: usize,
    pub agents: usize,
    pub actions: usize,
    pub embed: usize,
}

/// The coefficients of the spec that enter these terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgSettings {
    pub temperature: f32,
    pub alpha: f32,
    pub kl_epsilon: f32,
}

#[derive(Debug, Clone, Copy)]
pub struct CgInputs<'a> {
    pub q: &'a [f32],
    pub avail: &'a [f32],
    pub chosen: &'a [i64],
    pub w1: &'a [f32],
    pub b1: &'a [f32],
    pub wf: &'a [f32],
    pub v: &'a [f32],
}

/// The inputs owned (what the backward pass keeps between the passes).
#[derive(Debug, Clone, PartialEq)]
pub struct CgData {
    pub q: Vec<f32>,
    pub avail: Vec<f32>,
    pub chosen: Vec<i64>,
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub wf: Vec<f32>,
    pub v: Vec<f32>,
}

impl CgData {
    pub fn inputs(&self) -> CgInputs<'_> {
        CgInputs {
            q: &self.q,
            avail: &self.avail,
            chosen: &self.chosen,
            w1: &self.w1,
            b1: &self.b1,
            wf: &self.wf,
            v: &self.v,
        }
    }
}

impl CgShape {
    fn check(&self, x: &CgInputs) {
        let (r, n, a, e) = (self.rows, self.agents, self.actions, self.embed);
        assert!(a >= 2, "CGRPA needs the no-op and stop actions");
        assert_eq!(x.q.len(), r * n * a, "q is [rows, agents, actions]");
        assert_eq!(x.avail.len(), r * n * a, "avail is [rows, agents, actions]");
        assert_eq!(x.chosen.len(), r * n, "chosen is [rows, agents]");
        assert_eq!(x.w1.len(), r * n * e, "w1 is [rows, agents, embed]");
        assert_eq!(x.b1.len(), r * e, "b1 is [rows, embed]");
        assert_eq!(x.wf.len(), r * e, "wf is [rows, embed]");
        assert_eq!(x.v.len(), r, "v is [rows]");
        assert!(
            x.chosen.iter().all(|&c| (0..a as i64).contains(&c)),
            "a chosen action is out of range"
        );
    }
}

/// The terms, and what the backward pass needs.
#[derive(Debug, Clone, PartialEq)]
pub struct CgForward {
    /// A_i [rows, agents].
    pub advantage: Vec<f32>,
    /// KL(pi_i || pi_g) [rows, agents] (zero for dead agents).
    pub kl: Vec<f32>,
    /// log pi_i [rows, agents, actions] (empty from `forward_values`).
    pub log_pi: Vec<f32>,
    /// f(q, s) at the chosen actions [rows].
    pub q_tot: Vec<f32>,
    /// Each row's place in the arrays below, `IDLE` for an idle row: only the rows the
    /// backward pass visits keep its state, so a batch's padded steps cost no memory.
    slot: Vec<u32>,
    pi: Vec<f32>,
    /// log of the renormalised group policy [slots, agents, actions].
    log_pi_g: Vec<f32>,
    /// f at each variant (i, a) [slots, agents, actions].
    variant: Vec<f32>,
    /// The pre-activation c = q W1 + b1 at the chosen actions [slots, embed].
    pre: Vec<f32>,
    /// The backward pass's sums over each agent's variants, so that it needs no pass
    /// over (agent, action, embedding) of its own (empty for `forward_values`):
    /// sum_a pi elu(pre), sum_a pi elu'(pre), sum_a pi d elu'(pre) [slots, agents, embed]
    /// and dF(i, a)/dd = sum_e w_final W1_i elu'(pre) [slots, agents, actions].
    sums: Option<VariantSums>,
}

#[derive(Debug, Clone, PartialEq)]
struct VariantSums {
    elu: Vec<f32>,
    slope: Vec<f32>,
    slope_d: Vec<f32>,
    d_value: Vec<f32>,
}

/// Gradients of the loss with respect to the inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct CgGrads {
    pub q: Vec<f32>,
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub wf: Vec<f32>,
    pub v: Vec<f32>,
}

/// The loss's gradients of the outputs; `log_pi` may be absent (no policy-gradient term).
#[derive(Debug, Clone, Copy)]
pub struct CgOutputGrads<'a> {
    pub advantage: &'a [f32],
    pub kl: &'a [f32],
    pub log_pi: Option<&'a [f32]>,
}

/// The terms with what `backward` needs.
pub fn forward(s: CgShape, set: CgSettings, x: &CgInputs) -> CgForward {
    dispatch_forward::<true>(s, set, x)
}

/// A and KL alone (no backward pass will follow: the target side); log pi and
/// everything else lives in one row's scratch, so `log_pi` comes back empty.
pub fn forward_values(s: CgShape, set: CgSettings, x: &CgInputs) -> CgForward {
    dispatch_forward::<false>(s, set, x)
}

fn dispatch_forward<const SUMS: bool>(s: CgShape, set: CgSettings, x: &CgInputs) -> CgForward {
    s.check(x);
    match simd::active() {
        // SAFETY: `simd::active` never names a path the CPU lacks.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe { forward_avx512::<SUMS>(s, set, x) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { forward_avx2::<SUMS>(s, set, x) },
        // SAFETY: the portable exp needs no special instructions.
        _ => unsafe { forward_rows::<SUMS, PortableExp>(s, set, x) },
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn forward_avx512<const SUMS: bool>(s: CgShape, set: CgSettings, x: &CgInputs) -> CgForward {
    // SAFETY: this function is compiled for (and only called on) CPUs with avx512f.
    unsafe { forward_rows::<SUMS, Avx512Exp>(s, set, x) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn forward_avx2<const SUMS: bool>(s: CgShape, set: CgSettings, x: &CgInputs) -> CgForward {
    // SAFETY: this function is compiled for (and only called on) CPUs with AVX2 and FMA.
    unsafe { forward_rows::<SUMS, Avx2Exp>(s, set, x) }
}

/// A row where no agent is alive and each has at most one available action (a padded
/// step, or every agent dead: only no-op): A = KL = 0, log pi = 0 at the one action, and
/// no gradient reaches its inputs, so both passes skip it (its outputs stay zero).
fn idle_row(av: &[f32], n: usize, na: usize) -> bool {
    (0..n).all(|i| {
        let ai = &av[i * na..(i + 1) * na];
        ai[1] == 0.0 && ai.iter().filter(|&&a| a != 0.0).count() <= 1
    })
}

/// The slot of an idle row (`CgForward::slot`).
const IDLE: u32 = u32::MAX;

/// Each row's slot in the per-row state (idle rows get none), and the number of slots.
fn row_slots(x: &CgInputs, n: usize, na: usize, rows: usize) -> (Vec<u32>, usize) {
    let mut next = 0u32;
    let slot = (0..rows)
        .map(|r| {
            if idle_row(&x.avail[r * n * na..(r + 1) * n * na], n, na) {
                IDLE
            } else {
                next += 1;
                next - 1
            }
        })
        .collect();
    (slot, next as usize)
}

/// Lanes per block: the embedding is walked in whole vector registers (fixed-size
/// arrays, so that LLVM drops the bounds checks and vectorises).
const L: usize = LANES;

/// Horizontal sum as a tree (register shuffles), not a chain of 16 dependent adds.
#[inline(always)]
fn hsum(v: [f32; L]) -> f32 {
    let mut h = [0f32; 8];
    for l in 0..8 {
        h[l] = v[l] + v[l + 8];
    }
    let q = [h[0] + h[4], h[1] + h[5], h[2] + h[6], h[3] + h[7]];
    (q[0] + q[2]) + (q[1] + q[3])
}

/// f at a shifted pre-activation: sum_e wf_e elu(c_e + d u_e) (without V).
#[inline(always)]
fn shifted_value(c: &[f32], u: &[f32], wf: &[f32], d: f32) -> f32 {
    let mut lanes = [0f32; L];
    let (cc, uc, wc) = (c.chunks_exact(L), u.chunks_exact(L), wf.chunks_exact(L));
    let tail: f32 = (cc
        .remainder()
        .iter()
        .zip(uc.remainder())
        .zip(wc.remainder()))
    .map(|((&c, &u), &w)| w * elu_and_slope(d.mul_add(u, c)).0)
    .sum();
    for ((cb, ub), wb) in cc.zip(uc).zip(wc) {
        let cb: &[f32; L] = cb.try_into().expect("a block");
        let ub: &[f32; L] = ub.try_into().expect("a block");
        let wb: &[f32; L] = wb.try_into().expect("a block");
        for l in 0..L {
            let (el, _) = elu_and_slope(d.mul_add(ub[l], cb[l]));
            lanes[l] = wb[l].mul_add(el, lanes[l]);
        }
    }
    hsum(lanes) + tail
}

/// One agent's variants at once: out[j] = sum_e wf_e elu(c_e + ds[j] u_e). The
/// variants are the inner loop so that their exp chains overlap (one variant's two
/// vector blocks alone are bound by the exp polynomial's latency). With SUMS, also the
/// backward pass's sums (`VariantSums`) with the variants' weights `pis`.
///
/// # Safety
/// The CPU has what `X` uses.
#[inline(always)]
unsafe fn shifted_values<const SUMS: bool, X: ExpLanes>(
    (c, u, wf): (&[f32], &[f32], &[f32]),
    (ds, pis): (&[f32], &[f32]),
    (acc, acc_d): (&mut [[f32; L]], &mut [[f32; L]]),
    out: &mut [f32],
    (s_el, s_sl, s_sld, d_value): (&mut [f32], &mut [f32], &mut [f32], &mut [f32]),
) {
    let m = ds.len();
    let (acc, acc_d) = (&mut acc[..m], &mut acc_d[..m]);
    acc.fill([0.0; L]);
    acc_d.fill([0.0; L]);
    let blocks = c.len() / L;
    for b in 0..blocks {
        let span = b * L..(b + 1) * L;
        let cb: &[f32; L] = c[span.clone()].try_into().expect("a block");
        let ub: &[f32; L] = u[span.clone()].try_into().expect("a block");
        let wb: &[f32; L] = wf[span.clone()].try_into().expect("a block");
        let mut wu = [0f32; L];
        let (mut el_sum, mut sl_sum, mut sld_sum) = ([0f32; L], [0f32; L], [0f32; L]);
        for l in 0..L {
            wu[l] = wb[l] * ub[l];
        }
        for (((a, ad), &d), &p) in acc.iter_mut().zip(acc_d.iter_mut()).zip(ds).zip(pis) {
            let pd = p * d;
            let pre: [f32; L] = std::array::from_fn(|l| d.mul_add(ub[l], cb[l]));
            // SAFETY: the caller's guarantee.
            let ex = unsafe { X::exp_lanes(pre.map(|v| v.min(0.0))) };
            // Whole-array steps on locals, which LLVM keeps in registers (accumulating
            // lane by lane through `a` itself, it left the elu after the block exp scalar).
            let el: [f32; L] = std::array::from_fn(|l| elu_and_slope_from(pre[l], ex[l]).0);
            let mut al = *a;
            for l in 0..L {
                al[l] = wb[l].mul_add(el[l], al[l]);
            }
            *a = al;
            if SUMS {
                let sl: [f32; L] = std::array::from_fn(|l| elu_and_slope_from(pre[l], ex[l]).1);
                let mut adl = *ad;
                for l in 0..L {
                    adl[l] = wu[l].mul_add(sl[l], adl[l]);
                    el_sum[l] = p.mul_add(el[l], el_sum[l]);
                    sl_sum[l] = p.mul_add(sl[l], sl_sum[l]);
                    sld_sum[l] = pd.mul_add(sl[l], sld_sum[l]);
                }
                *ad = adl;
            }
        }
        if SUMS {
            s_el[span.clone()].copy_from_slice(&el_sum);
            s_sl[span.clone()].copy_from_slice(&sl_sum);
            s_sld[span].copy_from_slice(&sld_sum);
        }
    }
    for j in 0..m {
        let (d, p) = (ds[j], pis[j]);
        let (mut tail, mut tail_d) = (0f32, 0f32);
        for k in blocks * L..c.len() {
            let (el, sl) = elu_and_slope(d.mul_add(u[k], c[k]));
            tail += wf[k] * el;
            if SUMS {
                tail_d += wf[k] * u[k] * sl;
                s_el[k] += p * el;
                s_sl[k] += p * sl;
                s_sld[k] += p * d * sl;
            }
        }
        out[j] = hsum(acc[j]) + tail;
        if SUMS {
            d_value[j] = hsum(acc_d[j]) + tail_d;
        }
    }
}

/// CGRPA's forward pass over every row (state), in the order of cgrpa.md's equations:
/// c = q W1 + b1 and Q_tot, the softmax policies, the counterfactual baseline B_i, the
/// group policy and KL_i, then A_i; each stage is marked below.
///
/// Why one long function: it is inlined into each SIMD path's `target_feature` entry
/// (`forward_avx512`, `forward_avx2`), and a row's scratch (its policies, the spread
/// per-agent values, the baseline's sums) stays in this frame's buffers across the
/// stages; split into functions, each stage would need those buffers passed through and
/// its own `target_feature` copy to keep the vector code. `forward_equals_the_definition`
/// and the learner's tests check it against the composed definition.
///
/// # Safety
/// The CPU has what `X` uses.
#[inline(always)]
unsafe fn forward_rows<const SUMS: bool, X: ExpLanes>(
    s: CgShape,
    set: CgSettings,
    x: &CgInputs,
) -> CgForward {
    let CgShape {
        rows,
        agents: n,
        actions: na,
        embed: e,
    } = s;
    let (slot, slots) = row_slots(x, n, na, rows);
    let mut out = CgForward {
        advantage: vec![0.0; rows * n],
        kl: vec![0.0; rows * n],
        log_pi: vec![0.0; if SUMS { rows * n * na } else { 0 }],
        q_tot: vec![0.0; rows],
        slot,
        // What only the backward pass reads is kept only for it (`forward_values` uses
        // one row's worth of scratch instead).
        pi: vec![0.0; if SUMS { slots * n * na } else { 0 }],
        log_pi_g: vec![0.0; if SUMS { slots * n * na } else { 0 }],
        variant: vec![0.0; if SUMS { slots * n * na } else { 0 }],
        pre: vec![0.0; slots * e],
        sums: SUMS.then(|| VariantSums {
            elu: vec![0.0; slots * n * e],
            slope: vec![0.0; slots * n * e],
            slope_d: vec![0.0; slots * n * e],
            d_value: vec![0.0; slots * n * na],
        }),
    };
    let mut chosen = vec![0f32; n];
    let mut pi_g = vec![0f32; na];
    // Per-agent values spread over the agent's actions [n, A].
    let mut spread = vec![0f32; n * na];
    let (mut ks, mut ds, mut pis) = (
        Vec::with_capacity(na),
        Vec::with_capacity(na),
        Vec::with_capacity(na),
    );
    let (mut fs, mut dvals) = (vec![0f32; na], vec![0f32; na]);
    let mut baseline = vec![0f32; n];
    let (mut base_el, mut base_sl) = (vec![0f32; e], vec![0f32; e]);
    let mut zero_ks = Vec::with_capacity(na);
    let (mut row_pi, mut row_log_pi_g, mut row_variant) =
        (vec![0f32; n * na], vec![0f32; n * na], vec![0f32; n * na]);
    let mut row_log_pi = vec![0f32; n * na];
    let (mut acc, mut acc_d) = (vec![[0f32; L]; na], vec![[0f32; L]; na]);
    for r in 0..rows {
        let cell = r * n * na..(r + 1) * n * na;
        let (q, av) = (&x.q[cell.clone()], &x.avail[cell.clone()]);
        if out.slot[r] == IDLE {
            continue;
        }
        let sl = out.slot[r] as usize;
        let w1 = &x.w1[r * n * e..(r + 1) * n * e];
        let (b1, wf, v) = (&x.b1[r * e..(r + 1) * e], &x.wf[r * e..(r + 1) * e], x.v[r]);
        for i in 0..n {
            chosen[i] = q[i * na + x.chosen[r * n + i] as usize];
        }
        // c = q W1 + b1 and Q_tot.
        let c = &mut out.pre[sl * e..(sl + 1) * e];
        c.copy_from_slice(b1);
        for i in 0..n {
            for (ck, &wk) in c.iter_mut().zip(&w1[i * e..(i + 1) * e]) {
                *ck = chosen[i].mul_add(wk, *ck);
            }
        }
        let c = &out.pre[sl * e..(sl + 1) * e];
        let f_chosen = shifted_value(c, c, wf, 0.0);
        out.q_tot[r] = f_chosen + v;
        if SUMS {
            for ((el, sl), &ck) in base_el.iter_mut().zip(base_sl.iter_mut()).zip(c) {
                (*el, *sl) = elu_and_slope(ck);
            }
        }
        // Softmax policies over available actions. The transcendental parts run over
        // the whole row at once (branch-free, so they vectorise), with each agent's
        // maximum and normaliser spread over its actions.
        let lp = if SUMS {
            &mut out.log_pi[cell.clone()]
        } else {
            &mut row_log_pi[..]
        };
        let row = if SUMS {
            sl * n * na..(sl + 1) * n * na
        } else {
            0..n * na
        };
        let pi = if SUMS {
            &mut out.pi[row.clone()]
        } else {
            &mut row_pi[..]
        };
        for ((z, &qa), &aa) in lp.iter_mut().zip(q).zip(av) {
            *z = if aa != 0.0 { qa / set.temperature } else { NEG };
        }
        for i in 0..n {
            let max = lp[i * na..(i + 1) * na].iter().fold(NEG, |m, &z| m.max(z));
            spread[i * na..(i + 1) * na].fill(max);
        }
        for ((p, &z), &m) in pi.iter_mut().zip(lp.iter()).zip(spread.iter()) {
            *p = fast_exp(z - m);
        }
        // pi = exp(z - max) / sum (one exp per action), log pi = z - logsumexp.
        for i in 0..n {
            let span = i * na..(i + 1) * na;
            let sum: f32 = pi[span.clone()].iter().sum();
            let lse = spread[i * na] + fast_ln(sum);
            let inv = 1.0 / sum;
            for (p, z) in pi[span.clone()].iter_mut().zip(&mut lp[span]) {
                *z -= lse;
                *p *= inv;
            }
        }
        // Counterfactual baseline B_i over the actions with pi > 0 (the available ones).
        baseline.fill(0.0);
        let variant = if SUMS {
            &mut out.variant[row.clone()]
        } else {
            &mut row_variant[..]
        };
        let mut no_sums: [&mut [f32]; 4] = [&mut [], &mut [], &mut [], &mut []];
        let alive = |i: usize| av[i * na + 1];
        for i in 0..n {
            // A dead agent's advantage is zero whatever its baseline, and the backward
            // pass skips its variants: nothing to compute (this also skips padded steps).
            if alive(i) == 0.0 {
                continue;
            }
            ks.clear();
            ds.clear();
            pis.clear();
            // Variants with d = 0 (the chosen action and exact ties) are f at c itself:
            // Q_tot's value, and the row's elu(c), elu'(c) for the sums.
            zero_ks.clear();
            let mut zero_p = 0f32;
            for a in 0..na {
                let k = i * na + a;
                if pi[k] != 0.0 {
                    let d = q[k] - chosen[i];
                    if d == 0.0 {
                        zero_ks.push(k);
                        zero_p += pi[k];
                    } else {
                        ks.push(k);
                        ds.push(d);
                        pis.push(pi[k]);
                    }
                }
            }
            let u = &w1[i * e..(i + 1) * e];
            let agent = (sl * n + i) * e..(sl * n + i + 1) * e;
            let sums = match out.sums.as_mut() {
                Some(sm) => (
                    &mut sm.elu[agent.clone()],
                    &mut sm.slope[agent.clone()],
                    &mut sm.slope_d[agent],
                    &mut dvals[..],
                ),
                None => {
                    let [a, b, c2, d2] = &mut no_sums;
                    (&mut **a, &mut **b, &mut **c2, &mut **d2)
                }
            };
            // SAFETY: the caller's guarantee.
            unsafe {
                shifted_values::<SUMS, X>(
                    (c, u, wf),
                    (&ds, &pis),
                    (&mut acc, &mut acc_d),
                    &mut fs[..ks.len()],
                    sums,
                )
            };
            for (j, (&k, &f)) in ks.iter().zip(&fs).enumerate() {
                variant[k] = f + v;
                baseline[i] += pi[k] * (f + v);
                if let Some(sm) = out.sums.as_mut() {
                    sm.d_value[sl * n * na + k] = dvals[j];
                }
            }
            if !zero_ks.is_empty() {
                baseline[i] += zero_p * (f_chosen + v);
                let d_value = match out.sums.as_mut() {
                    Some(sm) => {
                        let agent = (sl * n + i) * e..(sl * n + i + 1) * e;
                        let (s_el, s_sl) = (&mut sm.elu[agent.clone()], &mut sm.slope[agent]);
                        let mut dv = 0f32;
                        for k in 0..e {
                            s_el[k] = zero_p.mul_add(base_el[k], s_el[k]);
                            s_sl[k] = zero_p.mul_add(base_sl[k], s_sl[k]);
                            dv = (wf[k] * u[k]).mul_add(base_sl[k], dv);
                        }
                        dv
                    }
                    None => 0.0,
                };
                for &k in &zero_ks {
                    variant[k] = f_chosen + v;
                    if let Some(sm) = out.sums.as_mut() {
                        sm.d_value[sl * n * na + k] = d_value;
                    }
                }
            }
        }
        // Group policy over alive agents (stop, action 1, is available to the living).
        let count = (0..n).map(alive).sum::<f32>().max(1.0);
        pi_g.fill(0.0);
        for i in 0..n {
            if alive(i) != 0.0 {
                for (g, &p) in pi_g.iter_mut().zip(&pi[i * na..(i + 1) * na]) {
                    *g += p;
                }
            }
        }
        for g in &mut pi_g {
            *g /= count;
        }
        // pi_g renormalised on each agent's available actions, and KL_i.
        for i in 0..n {
            let span = i * na..(i + 1) * na;
            let total: f32 = pi_g.iter().zip(&av[span.clone()]).map(|(g, a)| g * a).sum();
            spread[span].fill(1.0 / total.max(set.kl_epsilon));
        }
        let lg = if SUMS {
            &mut out.log_pi_g[row]
        } else {
            &mut row_log_pi_g[..]
        };
        for i in 0..n {
            let span = i * na..(i + 1) * na;
            let inv = spread[i * na];
            for ((l, &a), &g) in lg[span.clone()].iter_mut().zip(&av[span]).zip(&pi_g) {
                *l = fast_ln(g * a * inv + set.kl_epsilon);
            }
        }
        for i in 0..n {
            let span = i * na..(i + 1) * na;
            let kl: f32 = (pi[span.clone()].iter().zip(&lp[span.clone()]))
                .zip(lg[span.clone()].iter().zip(&av[span]))
                .map(|((&p, &l), (&g, &a))| if a != 0.0 { p * (l - g) } else { 0.0 })
                .sum();
            let kl = kl * alive(i);
            out.kl[r * n + i] = kl;
            out.advantage[r * n + i] = (out.q_tot[r] - baseline[i] - set.alpha * kl) * alive(i);
        }
    }
    out
}

pub fn backward(
    s: CgShape,
    set: CgSettings,
    x: &CgInputs,
    fwd: &CgForward,
    g: &CgOutputGrads,
) -> CgGrads {
    s.check(x);
    assert_eq!(
        fwd.slot.len(),
        s.rows,
        "`fwd` is another shape's forward pass"
    );
    let cells = s.rows * s.agents;
    assert_eq!(
        g.advantage.len(),
        cells,
        "the advantage's gradient is [rows, agents]"
    );
    assert_eq!(g.kl.len(), cells, "the KL's gradient is [rows, agents]");
    if let Some(lp) = g.log_pi {
        assert_eq!(
            lp.len(),
            cells * s.actions,
            "log pi's gradient is [rows, agents, actions]"
        );
    }
    match simd::active() {
        // SAFETY: `simd::active` never names a path the CPU lacks.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx512 => unsafe { backward_avx512(s, set, x, fwd, g) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Simd::Avx2 => unsafe { backward_avx2(s, set, x, fwd, g) },
        _ => backward_rows(s, set, x, fwd, g),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn backward_avx512(
    s: CgShape,
    set: CgSettings,
    x: &CgInputs,
    fwd: &CgForward,
    g: &CgOutputGrads,
) -> CgGrads {
    backward_rows(s, set, x, fwd, g)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn backward_avx2(
    s: CgShape,
    set: CgSettings,
    x: &CgInputs,
    fwd: &CgForward,
    g: &CgOutputGrads,
) -> CgGrads {
    backward_rows(s, set, x, fwd, g)
}

/// The backward pass of `forward_rows`, row by row, the stages in reverse: A_i and KL_i,
/// B_i through the forward pass's sums, Q_tot = f(c), c = q W1 + b1, then the softmax.
/// One function for the reason `forward_rows` is one: it is inlined into each SIMD path's
/// entry and keeps a row's scratch across the stages; finite-difference tests and the
/// learner's autograd comparisons check it.
#[inline(always)]
fn backward_rows(
    s: CgShape,
    set: CgSettings,
    x: &CgInputs,
    fwd: &CgForward,
    g: &CgOutputGrads,
) -> CgGrads {
    let CgShape {
        rows,
        agents: n,
        actions: na,
        embed: e,
    } = s;
    let mut out = CgGrads {
        q: vec![0.0; rows * n * na],
        w1: vec![0.0; rows * n * e],
        b1: vec![0.0; rows * e],
        wf: vec![0.0; rows * e],
        v: vec![0.0; rows],
    };
    let mut chosen = vec![0f32; n];
    let mut g_chosen = vec![0f32; n];
    let mut pi_g = vec![0f32; na];
    let mut g_pi_g = vec![0f32; na];
    let mut g_pi = vec![0f32; n * na];
    let mut g_lp = vec![0f32; n * na];
    let mut g_c = vec![0f32; e];
    let sums = fwd
        .sums
        .as_ref()
        .expect("backward needs `forward`'s sums (`forward_values` keeps none)");
    for r in 0..rows {
        let cell = r * n * na..(r + 1) * n * na;
        let (q, av) = (&x.q[cell.clone()], &x.avail[cell.clone()]);
        if fwd.slot[r] == IDLE {
            continue;
        }
        let sl = fwd.slot[r] as usize;
        let kept = sl * n * na..(sl + 1) * n * na;
        let (pi, lp) = (&fwd.pi[kept.clone()], &fwd.log_pi[cell.clone()]);
        let (lg, variant) = (&fwd.log_pi_g[kept.clone()], &fwd.variant[kept]);
        let w1 = &x.w1[r * n * e..(r + 1) * n * e];
        let wf = &x.wf[r * e..(r + 1) * e];
        let c = &fwd.pre[sl * e..(sl + 1) * e];
        let g_adv = &g.advantage[r * n..(r + 1) * n];
        let g_kl = &g.kl[r * n..(r + 1) * n];
        for i in 0..n {
            chosen[i] = q[i * na + x.chosen[r * n + i] as usize];
        }
        g_chosen.fill(0.0);
        g_pi.fill(0.0);
        g_c.fill(0.0);
        match g.log_pi {
            Some(lp_grad) => g_lp.copy_from_slice(&lp_grad[cell.clone()]),
            None => g_lp.fill(0.0),
        }
        let alive = |i: usize| av[i * na + 1];
        // A_i = alive (Q_tot - B_i - alpha KL_i).
        let g_qtot: f32 = (0..n).map(|i| alive(i) * g_adv[i]).sum();
        // KL_i = alive sum_a avail pi (log pi - log pi_g).
        let count = (0..n).map(alive).sum::<f32>().max(1.0);
        pi_g.fill(0.0);
        for i in 0..n {
            if alive(i) != 0.0 {
                for (p, &v) in pi_g.iter_mut().zip(&pi[i * na..(i + 1) * na]) {
                    *p += v;
                }
            }
        }
        for p in &mut pi_g {
            *p /= count;
        }
        g_pi_g.fill(0.0);
        for i in 0..n {
            let g_kl_i = alive(i) * (g_kl[i] - set.alpha * g_adv[i]);
            if g_kl_i == 0.0 {
                continue;
            }
            let ai = &av[i * na..(i + 1) * na];
            let total: f32 = pi_g.iter().zip(ai).map(|(p, a)| p * a).sum();
            let norm = total.max(set.kl_epsilon);
            let mut g_norm = 0f32;
            for a in 0..na {
                let k = i * na + a;
                if ai[a] == 0.0 {
                    continue;
                }
                g_pi[k] += g_kl_i * (lp[k] - lg[k]);
                g_lp[k] += g_kl_i * pi[k];
                // log pi_g = ln(y + eps), y = pi_g / norm.
                let y = pi_g[a] / norm;
                let g_y = -g_kl_i * pi[k] / (y + set.kl_epsilon);
                g_pi_g[a] += g_y / norm;
                g_norm -= g_y * y / norm;
            }
            if total > set.kl_epsilon {
                for a in 0..na {
                    if ai[a] != 0.0 {
                        g_pi_g[a] += g_norm;
                    }
                }
            }
        }
        for j in 0..n {
            if alive(j) != 0.0 {
                for (gp, &gg) in g_pi[j * na..(j + 1) * na].iter_mut().zip(&g_pi_g) {
                    *gp += gg / count;
                }
            }
        }
        // B_i = sum_a pi F(i, a), through the forward pass's sums.
        for i in 0..n {
            let g_b = -alive(i) * g_adv[i];
            if g_b == 0.0 {
                continue;
            }
            let kept = (sl * n + i) * e..(sl * n + i + 1) * e;
            let (s_el, s_sl) = (&sums.elu[kept.clone()], &sums.slope[kept.clone()]);
            let s_sld = &sums.slope_d[kept];
            let g_wf = &mut out.wf[r * e..(r + 1) * e];
            let g_u = &mut out.w1[(r * n + i) * e..(r * n + i + 1) * e];
            for k in 0..e {
                g_wf[k] = g_b.mul_add(s_el[k], g_wf[k]);
                let gw = g_b * wf[k];
                g_c[k] = gw.mul_add(s_sl[k], g_c[k]);
                g_u[k] = gw.mul_add(s_sld[k], g_u[k]);
            }
            let mut pi_sum = 0f32;
            for a in 0..na {
                let k = i * na + a;
                if pi[k] == 0.0 {
                    continue;
                }
                g_pi[k] += g_b * variant[k];
                let g_d = g_b * pi[k] * sums.d_value[sl * n * na + k];
                out.q[r * n * na + k] += g_d;
                g_chosen[i] -= g_d;
                pi_sum += pi[k];
            }
            out.v[r] += g_b * pi_sum;
        }
        // Q_tot = f(c).
        if g_qtot != 0.0 {
            let g_wf = &mut out.wf[r * e..(r + 1) * e];
            for (((gw, gc), &ck), &wk) in g_wf.iter_mut().zip(g_c.iter_mut()).zip(c).zip(wf) {
                let (el, sl) = elu_and_slope(ck);
                *gw = g_qtot.mul_add(el, *gw);
                *gc += g_qtot * wk * sl;
            }
            out.v[r] += g_qtot;
        }
        // c = sum_j q_j W1_j + b1.
        for (gb, &gc) in out.b1[r * e..(r + 1) * e].iter_mut().zip(&g_c) {
            *gb += gc;
        }
        for j in 0..n {
            let span = r * n * e + j * e..r * n * e + (j + 1) * e;
            let mut dot = 0f32;
            for ((gw, &gc), &w) in out.w1[span]
                .iter_mut()
                .zip(&g_c)
                .zip(&w1[j * e..(j + 1) * e])
            {
                *gw = chosen[j].mul_add(gc, *gw);
                dot = gc.mul_add(w, dot);
            }
            g_chosen[j] += dot;
        }
        // Softmax: log pi = z - logsumexp(z) over available actions, z = Q / T.
        for i in 0..n {
            let span = i * na..(i + 1) * na;
            let mut sum = 0f32;
            for k in span.clone() {
                if av[k] != 0.0 {
                    g_lp[k] += g_pi[k] * pi[k];
                    sum += g_lp[k];
                }
            }
            for k in span {
                if av[k] != 0.0 {
                    out.q[r * n * na + k] += (g_lp[k] - pi[k] * sum) / set.temperature;
                }
            }
            out.q[r * n * na + i * na + x.chosen[r * n + i] as usize] += g_chosen[i];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const SHAPE: CgShape = CgShape {
        rows: 4,
        agents: 3,
        actions: 5,
        embed: 20,
    };
    const SET: CgSettings = CgSettings {
        temperature: 0.7,
        alpha: 0.3,
        kl_epsilon: 1e-8,
    };

    type Case = CgData;

    /// Random utilities and weights; agent 2 of row 3 is dead (only no-op), row 1 has
    /// no living agent (a padded step, between live ones so that its missing slot
    /// shifts the later rows' state), each living agent has some unavailable actions,
    /// and agent 0 of row 0 has a tie with its chosen action.
    fn case(seed: u64) -> Case {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let CgShape {
            rows,
            agents: n,
            actions: na,
            embed: e,
        } = SHAPE;
        let mut f = |len: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..len).map(|_| rng.random_range(lo..hi)).collect()
        };
        let q = f(rows * n * na, -1.0, 1.0);
        let w1 = f(rows * n * e, 0.0, 0.6);
        let b1 = f(rows * e, -0.5, 0.5);
        let wf = f(rows * e, 0.0, 0.6);
        let v = f(rows, -0.5, 0.5);
        let mut avail = vec![1f32; rows * n * na];
        let mut chosen = vec![0i64; rows * n];
        for r in 0..rows {
            for i in 0..n {
                let k = (r * n + i) * na;
                avail[k] = 0.0; // no-op is for the dead
                avail[k + 2 + (r + i) % (na - 2)] = 0.0;
                chosen[r * n + i] = if (r + i) % (na - 2) == 1 { 4 } else { 3 };
                if (r == 3 && i == 2) || r == 1 {
                    avail[k..k + na].fill(0.0);
                    avail[k] = 1.0;
                    chosen[r * n + i] = 0;
                }
            }
        }
        // A tie: another available action with the chosen one's utility (d = 0).
        let mut q = q;
        q[4] = q[3];
        Case {
            q,
            avail,
            chosen,
            w1,
            b1,
            wf,
            v,
        }
    }

    /// The definition in f64, one row at a time: (A, KL, log pi).
    fn slow(c: &Case) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let CgShape {
            rows,
            agents: n,
            actions: na,
            embed: e,
        } = SHAPE;
        let elu = |x: f64| if x > 0.0 { x } else { x.exp() - 1.0 };
        let (mut adv, mut kls, mut lps) = (vec![], vec![], vec![]);
        for r in 0..rows {
            let q = |i: usize, a: usize| c.q[(r * n + i) * na + a] as f64;
            let av = |i: usize, a: usize| c.avail[(r * n + i) * na + a] as f64;
            let f = |qs: &[f64]| -> f64 {
                (0..e)
                    .map(|k| {
                        let pre = c.b1[r * e + k] as f64
                            + (0..n)
                                .map(|j| qs[j] * c.w1[(r * n + j) * e + k] as f64)
                                .sum::<f64>();
                        c.wf[r * e + k] as f64 * elu(pre)
                    })
                    .sum::<f64>()
                    + c.v[r] as f64
            };
            let chosen: Vec<f64> = (0..n).map(|i| q(i, c.chosen[r * n + i] as usize)).collect();
            let q_tot = f(&chosen);
            let mut pi = vec![vec![0f64; na]; n];
            let mut lp = vec![vec![0f64; na]; n];
            for i in 0..n {
                let z: Vec<f64> = (0..na)
                    .map(|a| {
                        if av(i, a) != 0.0 {
                            q(i, a) / SET.temperature as f64
                        } else {
                            NEG as f64
                        }
                    })
                    .collect();
                let max = z.iter().cloned().fold(f64::MIN, f64::max);
                let lse = max + z.iter().map(|v| (v - max).exp()).sum::<f64>().ln();
                for a in 0..na {
                    lp[i][a] = z[a] - lse;
                    pi[i][a] = lp[i][a].exp();
                }
            }
            let alive: Vec<f64> = (0..n).map(|i| av(i, 1)).collect();
            let count = alive.iter().sum::<f64>().max(1.0);
            let pg: Vec<f64> = (0..na)
                .map(|a| (0..n).map(|i| alive[i] * pi[i][a]).sum::<f64>() / count)
                .collect();
            for i in 0..n {
                let mut b = 0.0;
                for a in 0..na {
                    let mut qs = chosen.clone();
                    qs[i] = q(i, a);
                    b += pi[i][a] * f(&qs);
                }
                let norm = (0..na)
                    .map(|a| pg[a] * av(i, a))
                    .sum::<f64>()
                    .max(SET.kl_epsilon as f64);
                let kl: f64 = (0..na)
                    .map(|a| {
                        let lg = (pg[a] * av(i, a) / norm + SET.kl_epsilon as f64).ln();
                        pi[i][a] * (lp[i][a] - lg) * av(i, a)
                    })
                    .sum::<f64>()
                    * alive[i];
                kls.push(kl);
                adv.push((q_tot - b - SET.alpha as f64 * kl) * alive[i]);
                lps.extend(lp[i].iter());
            }
        }
        (adv, kls, lps)
    }

    #[test]
    fn forward_equals_the_definition() {
        let case = case(1);
        let out = forward(SHAPE, SET, &case.inputs());
        let (adv, kl, lp) = slow(&case);
        for (k, (g, w)) in out.advantage.iter().zip(&adv).enumerate() {
            assert!((*g as f64 - w).abs() < 1e-5, "A[{k}] = {g}, want {w}");
        }
        for (g, w) in out.kl.iter().zip(&kl) {
            assert!((*g as f64 - w).abs() < 1e-5, "KL = {g}, want {w}");
        }
        for (k, (g, w)) in out.log_pi.iter().zip(&lp).enumerate() {
            if case.avail[k] != 0.0 {
                assert!((*g as f64 - w).abs() < 1e-5, "log pi[{k}] = {g}, want {w}");
            }
        }
        // Without the backward pass's sums the terms are the same.
        let values = forward_values(SHAPE, SET, &case.inputs());
        assert!(values.sums.is_none() && values.log_pi.is_empty());
        assert_eq!((&values.advantage, &values.kl), (&out.advantage, &out.kl));
        // Dead agents have no advantage and no KL; living ones have a positive KL.
        let n = SHAPE.agents;
        let dead = |k: usize| k == 3 * n + 2 || (n..2 * n).contains(&k);
        for k in (0..out.kl.len()).filter(|&k| dead(k)) {
            assert_eq!((out.advantage[k], out.kl[k]), (0.0, 0.0));
        }
        assert!(out.kl.iter().enumerate().all(|(k, &v)| dead(k) || v > 0.0));
        // The idle row keeps no state for the backward pass: three rows' worth of it.
        assert_eq!(out.slot, vec![0, IDLE, 1, 2]);
        let e = SHAPE.embed;
        assert_eq!(out.pre.len(), 3 * e);
        assert_eq!(out.pi.len(), 3 * n * SHAPE.actions);
        assert_eq!(out.sums.as_ref().map(|s| s.elu.len()), Some(3 * n * e));
    }

    /// The portable path (what a CPU without AVX-512 runs) gives this CPU's results.
    #[test]
    fn every_kernel_path_gives_the_same_terms() {
        let case = case(3);
        // SAFETY: the portable exp needs no special instructions.
        let portable = unsafe { forward_rows::<true, PortableExp>(SHAPE, SET, &case.inputs()) };
        for path in simd::available() {
            let got = simd::with(path, || forward(SHAPE, SET, &case.inputs()));
            assert_eq!(portable, got, "the {path} path");
        }
    }

    /// The gradient of L = <ga, A> + <gk, KL> + <gl, log pi> with respect to every input
    /// against central differences of the f64 definition.
    #[test]
    fn gradients_equal_finite_differences() {
        let case = case(2);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let cells = SHAPE.rows * SHAPE.agents;
        let mut rand =
            |len: usize| -> Vec<f32> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let (ga, gk) = (rand(cells), rand(cells));
        // The policy-gradient term reaches log pi only at the chosen actions.
        let mut gl = vec![0f32; cells * SHAPE.actions];
        for (k, &c) in case.chosen.iter().enumerate() {
            gl[k * SHAPE.actions + c as usize] = rand(1)[0];
        }
        let fwd = forward(SHAPE, SET, &case.inputs());
        let grads = backward(
            SHAPE,
            SET,
            &case.inputs(),
            &fwd,
            &CgOutputGrads {
                advantage: &ga,
                kl: &gk,
                log_pi: Some(&gl),
            },
        );
        let loss = |c: &Case| -> f64 {
            let (a, k, l) = slow(c);
            let dot =
                |x: &[f64], g: &[f32]| x.iter().zip(g).map(|(x, &g)| x * g as f64).sum::<f64>();
            let l: Vec<f64> = l.iter().map(|&v| if v < -1e6 { 0.0 } else { v }).collect();
            dot(&a, &ga) + dot(&k, &gk) + dot(&l, &gl)
        };
        let eps = 1e-3f32;
        for which in 0..5 {
            let (name, len) = match which {
                0 => ("q", case.q.len()),
                1 => ("w1", case.w1.len()),
                2 => ("b1", case.b1.len()),
                3 => ("wf", case.wf.len()),
                _ => ("v", case.v.len()),
            };
            for idx in 0..len {
                if which == 0 && case.avail[idx] == 0.0 {
                    assert_eq!(grads.q[idx], 0.0, "unavailable actions get no gradient");
                    continue;
                }
                let nudge = |delta: f32| {
                    let mut c = case.clone();
                    let slot = match which {
                        0 => &mut c.q,
                        1 => &mut c.w1,
                        2 => &mut c.b1,
                        3 => &mut c.wf,
                        _ => &mut c.v,
                    };
                    slot[idx] += delta;
                    loss(&c)
                };
                let numeric = (nudge(eps) - nudge(-eps)) / (2.0 * eps as f64);
                let got = match which {
                    0 => grads.q[idx],
                    1 => grads.w1[idx],
                    2 => grads.b1[idx],
                    3 => grads.wf[idx],
                    _ => grads.v[idx],
                } as f64;
                assert!(
                    (got - numeric).abs() < 2e-3 * (1.0 + numeric.abs()),
                    "d{name}[{idx}]: kernel {got}, finite differences {numeric}"
                );
            }
        }
    }
}
