//! CGRPA's counterfactual baseline through the QMIX mixer, fused into one pass.
//!
//! B_i = sum_a pi_i(a) * f(q_1..Q_i(a)..q_n, s). QMIX's first layer is linear in the
//! utilities, so replacing q_i by Q_i(a) only shifts the joint pre-activation:
//! pre(i, a) = c + d_{i,a} u_i with c = q W1 + b1, u_i = row i of |W1| and
//! d_{i,a} = Q_i(a) - q_i. Materialising the n x |A| variants as tensors costs n x |A| x
//! embed floats per (batch, step) in every forward and backward op (1.8 GB on MMM2) and
//! thousands of tiny batched matmuls; this kernel walks them once, keeps nothing but the
//! inputs and returns the first derivatives of B_i with respect to each input. The
//! learner turns those into an autograd graph with a first-order surrogate (see
//! `nets::MixWeights::counterfactual_baseline`).
//!
//! Pure code on slices: no tensors, so it is unit-tested against a plain f64 loop.
//! The state value V(s) is left to the caller: it adds V * sum_a pi_i(a).

use crate::train::fastmath::elu_and_slope;

/// Sizes: `rows` (batch x time), `agents`, `actions`, `embed` (the mixer's width).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CfShape {
    pub rows: usize,
    pub agents: usize,
    pub actions: usize,
    pub embed: usize,
}

/// Row-major inputs. c [rows, embed], u [rows, agents, embed], d and pi
/// [rows, agents, actions], w [rows, embed] (the mixer's |w_final|).
#[derive(Debug, Clone, Copy)]
pub struct CfInputs<'a> {
    pub c: &'a [f32],
    pub u: &'a [f32],
    pub d: &'a [f32],
    pub pi: &'a [f32],
    pub w: &'a [f32],
}

/// dB_i / d(input), laid out like B's row and agent then the input's own axis:
/// dc, du, dw [rows, agents, embed]; dd, dpi [rows, agents, actions].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CfJacobians {
    pub dc: Vec<f32>,
    pub du: Vec<f32>,
    pub dw: Vec<f32>,
    pub dd: Vec<f32>,
    pub dpi: Vec<f32>,
}

/// B_i without V [rows, agents], and the Jacobians when asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct CfOutput {
    pub baseline: Vec<f32>,
    pub jacobians: Option<CfJacobians>,
}

impl CfShape {
    fn check(&self, x: &CfInputs) {
        let (r, n, a, e) = (self.rows, self.agents, self.actions, self.embed);
        assert_eq!(x.c.len(), r * e, "c is [rows, embed]");
        assert_eq!(x.u.len(), r * n * e, "u is [rows, agents, embed]");
        assert_eq!(x.d.len(), r * n * a, "d is [rows, agents, actions]");
        assert_eq!(x.pi.len(), r * n * a, "pi is [rows, agents, actions]");
        assert_eq!(x.w.len(), r * e, "w is [rows, embed]");
    }
}

/// The fused baseline. Actions with pi = 0 (unavailable ones) add nothing to B, and
/// their derivatives are multiplied by pi = 0 on the way back through the softmax, so
/// they are skipped (their dpi is left at 0).
pub fn counterfactual_baseline(shape: CfShape, x: &CfInputs, with_jacobians: bool) -> CfOutput {
    shape.check(x);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { baseline_avx512(shape, x, with_jacobians) };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for.
            return unsafe { baseline_avx2(shape, x, with_jacobians) };
        }
    }
    baseline_generic(shape, x, with_jacobians)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn baseline_avx512(shape: CfShape, x: &CfInputs, with_jacobians: bool) -> CfOutput {
    baseline_generic(shape, x, with_jacobians)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn baseline_avx2(shape: CfShape, x: &CfInputs, with_jacobians: bool) -> CfOutput {
    baseline_generic(shape, x, with_jacobians)
}

#[inline(always)]
fn baseline_generic(shape: CfShape, x: &CfInputs, with_jacobians: bool) -> CfOutput {
    if with_jacobians {
        baseline_rows::<true>(shape, x)
    } else {
        baseline_rows::<false>(shape, x)
    }
}

/// Lanes per block: the embedding (32 in QMIX) is walked in fixed-size blocks so that
/// each block is whole vector registers; a loop over a 32-long slice would be left to
/// LLVM's scalar remainder.
const LANES: usize = 16;

#[inline(always)]
fn baseline_rows<const JAC: bool>(shape: CfShape, x: &CfInputs) -> CfOutput {
    let CfShape {
        rows,
        agents: n,
        actions: na,
        embed: e,
    } = shape;
    let mut baseline = vec![0f32; rows * n];
    let mut jac = JAC.then(|| CfJacobians {
        dc: vec![0f32; rows * n * e],
        du: vec![0f32; rows * n * e],
        dw: vec![0f32; rows * n * e],
        dd: vec![0f32; rows * n * na],
        dpi: vec![0f32; rows * n * na],
    });
    let mut acc = vec![0f32; e];
    let mut dc = vec![0f32; e];
    let mut du = vec![0f32; e];
    let mut wu = vec![0f32; e];
    for r in 0..rows {
        let c = &x.c[r * e..(r + 1) * e];
        let w = &x.w[r * e..(r + 1) * e];
        for i in 0..n {
            let ri = r * n + i;
            let u = &x.u[ri * e..(ri + 1) * e];
            for ((wu, &wk), &uk) in wu.iter_mut().zip(w).zip(u) {
                *wu = wk * uk;
            }
            // acc = sum_a pi_a elu(pre_a): B_i = w . acc, and acc is also dB_i/dw.
            acc.fill(0.0);
            dc.fill(0.0);
            du.fill(0.0);
            for a in 0..na {
                let p = x.pi[ri * na + a];
                if p == 0.0 {
                    continue;
                }
                let d = x.d[ri * na + a];
                let row = Row { c, u, w, wu: &wu };
                let (f_a, g_a) = row.pass::<JAC>(p, d, &mut acc, &mut dc, &mut du);
                if let Some(j) = jac.as_mut() {
                    j.dpi[ri * na + a] = f_a;
                    j.dd[ri * na + a] = p * g_a;
                }
            }
            baseline[ri] = dot(w, &acc);
            if let Some(j) = jac.as_mut() {
                let span = ri * e..(ri + 1) * e;
                j.dw[span.clone()].copy_from_slice(&acc);
                for (((jc, ju), (&c, &u)), &wk) in j.dc[span.clone()]
                    .iter_mut()
                    .zip(j.du[span].iter_mut())
                    .zip(dc.iter().zip(&du))
                    .zip(w)
                {
                    *jc = c * wk;
                    *ju = u * wk;
                }
            }
        }
    }
    CfOutput {
        baseline,
        jacobians: jac,
    }
}

/// One (row, agent): the shared pre-activation c, the agent's weights u, |w_final| w
/// and w * u.
struct Row<'a> {
    c: &'a [f32],
    u: &'a [f32],
    w: &'a [f32],
    wu: &'a [f32],
}

impl Row<'_> {
    /// Variant (i, a) with probability p and shift d: adds p elu(pre) to acc and (with
    /// JAC) p elu'(pre) to dc, p d elu'(pre) to du; returns f_a = w . elu(pre) and
    /// g_a = (w u) . elu'(pre).
    #[inline(always)]
    fn pass<const JAC: bool>(
        &self,
        p: f32,
        d: f32,
        acc: &mut [f32],
        dc: &mut [f32],
        du: &mut [f32],
    ) -> (f32, f32) {
        let e = self.c.len();
        let blocks = e / LANES;
        let mut fl = [0f32; LANES];
        let mut gl = [0f32; LANES];
        let pd = p * d;
        for b in 0..blocks {
            let s = b * LANES;
            let blk = |v: &[f32]| -> [f32; LANES] { v[s..s + LANES].try_into().expect("block") };
            let (c, u, w, wu) = (blk(self.c), blk(self.u), blk(self.w), blk(self.wu));
            let acc: &mut [f32; LANES] = (&mut acc[s..s + LANES]).try_into().expect("block");
            let dc: &mut [f32; LANES] = (&mut dc[s..s + LANES]).try_into().expect("block");
            let du: &mut [f32; LANES] = (&mut du[s..s + LANES]).try_into().expect("block");
            for l in 0..LANES {
                let (el, sl) = elu_and_slope(d.mul_add(u[l], c[l]));
                acc[l] = p.mul_add(el, acc[l]);
                fl[l] = w[l].mul_add(el, fl[l]);
                if JAC {
                    gl[l] = wu[l].mul_add(sl, gl[l]);
                    dc[l] = p.mul_add(sl, dc[l]);
                    du[l] = pd.mul_add(sl, du[l]);
                }
            }
        }
        let (mut f, mut g) = (hsum(fl), hsum(gl));
        for k in blocks * LANES..e {
            let (el, sl) = elu_and_slope(d.mul_add(self.u[k], self.c[k]));
            acc[k] += p * el;
            f += self.w[k] * el;
            if JAC {
                g += self.wu[k] * sl;
                dc[k] += p * sl;
                du[k] += pd * sl;
            }
        }
        (f, g)
    }
}

/// A dot product in blocks of lanes (a single running f32 sum cannot be reordered by
/// the compiler, so it would not vectorise).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..LANES {
            lanes[l] = x[l].mul_add(y[l], lanes[l]);
        }
    }
    hsum(lanes) + tail
}

/// Horizontal sum as a tree with fixed widths (register shuffles), not a chain of
/// dependent scalar adds.
#[inline(always)]
fn hsum(v: [f32; LANES]) -> f32 {
    let mut l8 = [0f32; 8];
    for l in 0..8 {
        l8[l] = v[l] + v[l + 8];
    }
    let mut l4 = [0f32; 4];
    for l in 0..4 {
        l4[l] = l8[l] + l8[l + 4];
    }
    (l4[0] + l4[2]) + (l4[1] + l4[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(len: usize, lo: f32, hi: f32, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(lo..hi)).collect()
    }

    struct Case {
        shape: CfShape,
        c: Vec<f32>,
        u: Vec<f32>,
        d: Vec<f32>,
        pi: Vec<f32>,
        w: Vec<f32>,
    }

    impl Case {
        fn new(seed: u64) -> Case {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let shape = CfShape {
                rows: 4,
                agents: 3,
                actions: 5,
                embed: 7,
            };
            let (r, n, a, e) = (shape.rows, shape.agents, shape.actions, shape.embed);
            let mut pi = random(r * n * a, 0.0, 1.0, &mut rng);
            pi[3] = 0.0; // an unavailable action
            for row in pi.chunks_mut(a) {
                let s: f32 = row.iter().sum();
                row.iter_mut().for_each(|p| *p /= s);
            }
            Case {
                shape,
                c: random(r * e, -2.0, 2.0, &mut rng),
                u: random(r * n * e, 0.0, 1.5, &mut rng),
                d: random(r * n * a, -2.0, 2.0, &mut rng),
                pi,
                w: random(r * e, 0.0, 1.0, &mut rng),
            }
        }

        fn inputs(&self) -> CfInputs<'_> {
            CfInputs {
                c: &self.c,
                u: &self.u,
                d: &self.d,
                pi: &self.pi,
                w: &self.w,
            }
        }

        /// The definition, in f64, one variant at a time.
        fn slow(&self, r: usize, i: usize) -> f64 {
            let CfShape {
                agents: n,
                actions: na,
                embed: e,
                ..
            } = self.shape;
            let mut b = 0.0;
            for a in 0..na {
                let p = self.pi[(r * n + i) * na + a] as f64;
                let d = self.d[(r * n + i) * na + a] as f64;
                let f: f64 = (0..e)
                    .map(|k| {
                        let pre = self.c[r * e + k] as f64 + d * self.u[(r * n + i) * e + k] as f64;
                        let elu = if pre > 0.0 { pre } else { pre.exp() - 1.0 };
                        self.w[r * e + k] as f64 * elu
                    })
                    .sum();
                b += p * f;
            }
            b
        }
    }

    #[test]
    fn baseline_equals_the_definition() {
        let case = Case::new(1);
        let out = counterfactual_baseline(case.shape, &case.inputs(), false);
        assert!(out.jacobians.is_none());
        for r in 0..case.shape.rows {
            for i in 0..case.shape.agents {
                let got = out.baseline[r * case.shape.agents + i] as f64;
                let want = case.slow(r, i);
                assert!((got - want).abs() < 1e-5, "B[{r},{i}] = {got}, want {want}");
            }
        }
    }

    #[test]
    fn jacobians_equal_finite_differences() {
        let case = Case::new(2);
        let out = counterfactual_baseline(case.shape, &case.inputs(), true);
        let j = out.jacobians.expect("asked for");
        let CfShape {
            rows,
            agents: n,
            actions: na,
            embed: e,
        } = case.shape;
        let h = 1e-3f32;
        // Central differences of the f64 definition, one input element at a time.
        let fd = |field: &str, idx: usize, r: usize, i: usize| -> f64 {
            let mut plus = Case::new(2);
            let mut minus = Case::new(2);
            for (cse, s) in [(&mut plus, h), (&mut minus, -h)] {
                let v = match field {
                    "c" => &mut cse.c,
                    "u" => &mut cse.u,
                    "d" => &mut cse.d,
                    "pi" => &mut cse.pi,
                    _ => &mut cse.w,
                };
                v[idx] += s;
            }
            (plus.slow(r, i) - minus.slow(r, i)) / (2.0 * h as f64)
        };
        let close = |got: f32, want: f64, what: String| {
            assert!((got as f64 - want).abs() < 2e-3, "{what}: {got} vs {want}");
        };
        for r in 0..rows {
            for i in 0..n {
                let ri = r * n + i;
                for k in 0..e {
                    close(
                        j.dc[ri * e + k],
                        fd("c", r * e + k, r, i),
                        format!("dc {ri} {k}"),
                    );
                    close(
                        j.du[ri * e + k],
                        fd("u", ri * e + k, r, i),
                        format!("du {ri} {k}"),
                    );
                    close(
                        j.dw[ri * e + k],
                        fd("w", r * e + k, r, i),
                        format!("dw {ri} {k}"),
                    );
                }
                for a in 0..na {
                    if case.pi[ri * na + a] == 0.0 {
                        assert_eq!(j.dd[ri * na + a], 0.0);
                        continue;
                    }
                    close(
                        j.dd[ri * na + a],
                        fd("d", ri * na + a, r, i),
                        format!("dd {ri} {a}"),
                    );
                    close(
                        j.dpi[ri * na + a],
                        fd("pi", ri * na + a, r, i),
                        format!("dpi {ri} {a}"),
                    );
                }
                // Another agent's u does not move B_i.
                let other = (r * n + (i + 1) % n) * e;
                assert_eq!(fd("u", other, r, i), 0.0);
            }
        }
    }

    #[test]
    fn zero_shift_gives_the_plain_joint_value() {
        // d = 0 for every action: each variant is the plain joint utility, so
        // B_i = sum_a pi_a (w . elu(c)) = w . elu(c).
        let mut case = Case::new(3);
        case.d.iter_mut().for_each(|d| *d = 0.0);
        let out = counterfactual_baseline(case.shape, &case.inputs(), false);
        let e = case.shape.embed;
        for r in 0..case.shape.rows {
            let plain: f64 = (0..e)
                .map(|k| {
                    let c = case.c[r * e + k] as f64;
                    case.w[r * e + k] as f64 * if c > 0.0 { c } else { c.exp() - 1.0 }
                })
                .sum();
            for i in 0..case.shape.agents {
                let got = out.baseline[r * case.shape.agents + i] as f64;
                assert!((got - plain).abs() < 1e-5, "{got} vs {plain}");
            }
        }
    }
}
