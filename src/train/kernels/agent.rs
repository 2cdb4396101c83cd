//! The shared GRU agent (Linear -> ReLU -> GRU cell -> Linear) over whole sequences,
//! forward and backward, on slices.
//!
//! Through libtorch's autograd the recurrence costs ~20 small ops per time step in each
//! direction, and on QMIX's sizes (a few dozen rows of 64 units) their dispatch costs
//! more than their arithmetic: the backward of a 3m batch took 4x its forward. Here
//! everything that does not depend on the previous step runs as one GEMM over all time
//! steps (the input layer, the GRU's input projection, the output layer and every weight
//! gradient); the loop over time holds one small GEMM and a fused gate pass per step.
//! The learner joins this to libtorch's autograd at the utilities: the Q-values enter the
//! loss as a leaf tensor, and its gradient comes back here (`nets::AgentTape`).
//!
//! Layout: rows are time-major, row `t * rows + r` is sequence `r` at step `t`; weights
//! are PyTorch's (`[out, in]`, GRU gates in the order r, z, n).
//!
//! Packed sequences (`forward_packed`): a batch of episodes is padded to its longest,
//! and on the larger maps most episodes end well before it (8m: ~47 real steps of 120).
//! Steps past an episode's end are masked out of every loss, so running the network on
//! them only costs time. With the sequences ordered longest first, the ones still
//! running at step `t` are the first `active[t]` rows, and only those are stored and
//! computed: step `t` holds rows `offset[t] .. offset[t] + active[t]` of every array.

use std::sync::Arc;

use crate::train::kernels::fastmath::{sigmoid, tanh};
use crate::train::kernels::gemm::{gemm, transpose};
use crate::train::kernels::simd::{self, Simd};

/// Sizes of the agent network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AgentShape {
    pub input: usize,
    pub hidden: usize,
    pub actions: usize,
}

/// The network's parameters, row-major as PyTorch stores them: w1 [H, D], b1 [H],
/// w_ih and w_hh [3H, H], b_ih and b_hh [3H], w2 [A, H], b2 [A].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AgentParams {
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub w_ih: Vec<f32>,
    pub w_hh: Vec<f32>,
    pub b_ih: Vec<f32>,
    pub b_hh: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
}

impl AgentParams {
    /// All zeros, shaped for `s` (a gradient accumulator).
    pub fn zeros(s: AgentShape) -> AgentParams {
        let (d, h, a) = (s.input, s.hidden, s.actions);
        AgentParams {
            w1: vec![0.0; h * d],
            b1: vec![0.0; h],
            w_ih: vec![0.0; 3 * h * h],
            w_hh: vec![0.0; 3 * h * h],
            b_ih: vec![0.0; 3 * h],
            b_hh: vec![0.0; 3 * h],
            w2: vec![0.0; a * h],
            b2: vec![0.0; a],
        }
    }

    /// The element-wise sum (two parts' gradients).
    pub fn plus(&self, o: &AgentParams) -> AgentParams {
        let add = |a: &[f32], b: &[f32]| -> Vec<f32> {
            assert_eq!(a.len(), b.len(), "parameters of different shapes");
            a.iter().zip(b).map(|(x, y)| x + y).collect()
        };
        AgentParams {
            w1: add(&self.w1, &o.w1),
            b1: add(&self.b1, &o.b1),
            w_ih: add(&self.w_ih, &o.w_ih),
            w_hh: add(&self.w_hh, &o.w_hh),
            b_ih: add(&self.b_ih, &o.b_ih),
            b_hh: add(&self.b_hh, &o.b_hh),
            w2: add(&self.w2, &o.w2),
            b2: add(&self.b2, &o.b2),
        }
    }

    /// The tensors in a fixed order (the order of `nets::AgentNet::parameters`).
    pub fn parts(&self) -> [&[f32]; 8] {
        [
            &self.w1, &self.b1, &self.w_ih, &self.w_hh, &self.b_ih, &self.b_hh, &self.w2, &self.b2,
        ]
    }

    fn check(&self, s: AgentShape) {
        let z = AgentParams::zeros(s);
        for (got, want) in self.parts().iter().zip(z.parts()) {
            assert_eq!(got.len(), want.len(), "agent parameters do not fit {s:?}");
        }
    }
}

/// What the backward pass needs from the forward one (time-major, see the module doc).
#[derive(Debug, Clone)]
pub struct AgentTape {
    pub shape: AgentShape,
    /// The inputs, shared with the caller (on MMM2 a batch's are ~40 MB: not copied).
    input: Arc<Vec<f32>>,
    /// Rows per step (non-increasing) and where each step's rows start.
    active: Vec<usize>,
    offsets: Vec<usize>,
    /// relu(input W1^T + b1) [M, H] (M = the sum of `active`).
    x: Vec<f32>,
    /// Each row's hidden state before its step (h_{t-1}, h_0 the initial state) [M, H].
    hin: Vec<f32>,
    /// Each row's hidden state after its step (h_t) [M, H].
    hout: Vec<f32>,
    r: Vec<f32>,
    z: Vec<f32>,
    n: Vec<f32>,
    /// The recurrent n-gate pre-activation h W_hn^T + b_hn (multiplied by r).
    ghn: Vec<f32>,
}

/// x [m, i] W^T + bias as a new [m, o], given W^T [i, o] row-major (`Transposed`). The
/// output starts as the bias rows (written once, not zeroed first: at a training batch's
/// sizes these buffers are megabytes, and every pass over them is memory traffic).
fn linear(x: &[f32], m: usize, i: usize, wt: &[f32], bias: &[f32], o: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(m * o);
    linear_append(x, m, i, wt, bias, o, &mut out);
    out
}

/// `linear` appended to `out` as m new rows.
fn linear_append(
    x: &[f32],
    m: usize,
    i: usize,
    wt: &[f32],
    bias: &[f32],
    o: usize,
    out: &mut Vec<f32>,
) {
    let start = out.len();
    for _ in 0..m {
        out.extend_from_slice(bias);
    }
    gemm((m, i, o), x, (i, 1), wt, (o, 1), 1.0, &mut out[start..], o);
}

/// `linear` into the first m rows of `out` (a buffer reused across time steps).
fn linear_into(x: &[f32], m: usize, i: usize, wt: &[f32], bias: &[f32], o: usize, out: &mut [f32]) {
    for row in out.chunks_exact_mut(o).take(m) {
        row.copy_from_slice(bias);
    }
    gemm((m, i, o), x, (i, 1), wt, (o, 1), 1.0, out, o);
}

/// The layers' weights transposed, so that every product of a forward pass has a
/// row-major right operand (`gemm`'s fast path). A training pass makes them once; the
/// actor keeps them for a whole episode (`forward_with`), since at one env step's size
/// (a few rows) transposing the ~25k weights cost as much as the step itself.
#[derive(Debug, Clone)]
pub struct Transposed {
    /// The shape they were made for (checked by every pass that uses them).
    shape: AgentShape,
    w1: Vec<f32>,
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    w2: Vec<f32>,
}

impl Transposed {
    pub fn of(p: &AgentParams, s: AgentShape) -> Transposed {
        p.check(s);
        let (d, h, a) = (s.input, s.hidden, s.actions);
        Transposed {
            shape: s,
            w1: transpose(&p.w1, h, d),
            w_ih: transpose(&p.w_ih, 3 * h, h),
            w_hh: transpose(&p.w_hh, 3 * h, h),
            w2: transpose(&p.w2, a, h),
        }
    }
}

/// dW [o, i] += dY^T [o, m] X [m, i], and db [o] += column sums of dY.
fn linear_grads(
    dy: &[f32],
    x: &[f32],
    m: usize,
    i: usize,
    o: usize,
    dw: &mut [f32],
    db: &mut [f32],
) {
    gemm((o, m, i), dy, (1, o), x, (i, 1), 1.0, dw, i);
    for row in dy.chunks_exact(o).take(m) {
        for (b, &g) in db.iter_mut().zip(row) {
            *b += g;
        }
    }
}

/// Runs the network over `steps` x `rows` inputs (time-major [T*R, D]) from the initial
/// hidden state `h0` [R, H] (zeros when None). Returns Q [T*R, A], the last hidden state
/// [R, H], and the tape for `backward` when `keep` is set.
pub fn forward(
    s: AgentShape,
    p: &AgentParams,
    steps: usize,
    rows: usize,
    input: &[f32],
    h0: Option<&[f32]>,
    keep: bool,
) -> (Vec<f32>, Vec<f32>, Option<AgentTape>) {
    forward_packed(s, p, &vec![rows; steps], input, h0, keep)
}

/// `forward` over packed sequences (see the module doc): step `t` runs the first
/// `active[t]` rows (non-increasing; `active[0]` rows in all, the rows of `h0`), and
/// `input` [M, D] and the returned Q [M, A] hold the steps' rows one step after the
/// other. The returned hidden state is the last step's [active[T-1], H].
pub fn forward_packed(
    s: AgentShape,
    p: &AgentParams,
    active: &[usize],
    input: &[f32],
    h0: Option<&[f32]>,
    keep: bool,
) -> (Vec<f32>, Vec<f32>, Option<AgentTape>) {
    forward_with(s, p, &Transposed::of(p, s), active, input, h0, keep)
}

/// `forward_packed` on inputs the tape shares instead of copying (the learner's).
pub fn forward_shared(
    s: AgentShape,
    p: &AgentParams,
    active: &[usize],
    input: &Arc<Vec<f32>>,
    h0: Option<&[f32]>,
    keep: bool,
) -> (Vec<f32>, Vec<f32>, Option<AgentTape>) {
    let wt = Transposed::of(p, s);
    let steps = (active, CHUNK_ROWS);
    forward_in_chunks(s, p, &wt, steps, Input::Shared(input), h0, keep)
}

/// A forward pass's inputs: borrowed (copied into the tape when one is kept) or shared.
#[derive(Clone, Copy)]
enum Input<'a> {
    Slice(&'a [f32]),
    Shared(&'a Arc<Vec<f32>>),
}

impl Input<'_> {
    fn slice(&self) -> &[f32] {
        match self {
            Input::Slice(v) => v,
            Input::Shared(v) => v,
        }
    }

    fn shared(&self) -> Arc<Vec<f32>> {
        match self {
            Input::Slice(v) => Arc::new(v.to_vec()),
            Input::Shared(v) => Arc::clone(v),
        }
    }
}

/// `forward_packed` with the weights' transposes made beforehand (`wt` must be
/// `Transposed::of(p, s)`).
pub fn forward_with(
    s: AgentShape,
    p: &AgentParams,
    wt: &Transposed,
    active: &[usize],
    input: &[f32],
    h0: Option<&[f32]>,
    keep: bool,
) -> (Vec<f32>, Vec<f32>, Option<AgentTape>) {
    let steps = (active, CHUNK_ROWS);
    forward_in_chunks(s, p, wt, steps, Input::Slice(input), h0, keep)
}

/// `forward_with` over `active` rows per step in chunks of at most `chunk_rows` rows
/// (the tests vary it).
fn forward_in_chunks(
    s: AgentShape,
    p: &AgentParams,
    wt: &Transposed,
    (active, chunk_rows): (&[usize], usize),
    inputs: Input,
    h0: Option<&[f32]>,
    keep: bool,
) -> (Vec<f32>, Vec<f32>, Option<AgentTape>) {
    p.check(s);
    assert_eq!(wt.shape, s, "transposed weights made for another shape");
    let input = inputs.slice();
    let (d, h, a) = (s.input, s.hidden, s.actions);
    assert!(!active.is_empty(), "at least one step");
    assert!(
        active.windows(2).all(|w| w[1] <= w[0]),
        "rows per step must not increase (sequences longest first)"
    );
    let rows = active[0];
    let offsets: Vec<usize> = active
        .iter()
        .scan(0, |acc, &k| {
            let o = *acc;
            *acc += k;
            Some(o)
        })
        .collect();
    let m: usize = active.iter().sum();
    assert_eq!(input.len(), m * d, "input is [sum(active), input]");
    // The input layer and the GRU's input projection run a chunk of steps at a time
    // (`step_chunks`), just before the recurrence reaches them: the chunk's gi stays in
    // cache, and the whole batch's (3H a row, the largest array of the pass) is never
    // formed.
    let chunks = step_chunks(&offsets, active, chunk_rows.max(rows));
    let widest = chunks.iter().map(|c| c.rows).max().unwrap_or(0);
    let mut x: Vec<f32> = Vec::with_capacity(m * h);
    let mut gi = vec![0f32; widest * 3 * h];
    // The per-step arrays grow one step at a time: each step's rows are zeroed just
    // before the gate pass writes them, while they are in cache, instead of the whole
    // array up front.
    let mut hin = Vec::with_capacity(m * h);
    let mut hout: Vec<f32> = Vec::with_capacity(m * h);
    match h0 {
        Some(h0) => {
            assert_eq!(h0.len(), rows * h, "h0 is [rows, hidden]");
            hin.extend_from_slice(h0);
        }
        None => hin.resize(rows * h, 0.0),
    }
    let saved = if keep { m * h } else { 0 };
    let mut r = Vec::with_capacity(saved);
    let mut z = Vec::with_capacity(saved);
    let mut n = Vec::with_capacity(saved);
    let mut ghn = Vec::with_capacity(saved);
    let mut gh = vec![0f32; rows * 3 * h];
    for chunk in &chunks {
        let (base, mc) = (chunk.base, chunk.rows);
        let start = x.len();
        let chunk_input = &input[base * d..(base + mc) * d];
        linear_append(chunk_input, mc, d, &wt.w1, &p.b1, h, &mut x);
        for v in &mut x[start..] {
            *v = v.max(0.0);
        }
        let xc = &x[start..];
        linear_into(xc, mc, h, &wt.w_ih, &p.b_ih, 3 * h, &mut gi[..mc * 3 * h]);
        for t in chunk.steps.clone() {
            let (o, k) = (offsets[t], active[t]);
            let span = o * h..(o + k) * h;
            if t > 0 {
                // The rows still running continue from their own previous step's state.
                let prev = offsets[t - 1] * h;
                hin.extend_from_slice(&hout[prev..prev + k * h]);
            }
            hout.resize(span.end, 0.0);
            let h_prev = &hin[span.clone()];
            linear_into(h_prev, k, h, &wt.w_hh, &p.b_hh, 3 * h, &mut gh[..k * 3 * h]);
            let gates = GateRows {
                gi: &gi[(o - base) * 3 * h..(o - base + k) * 3 * h],
                gh: &gh[..k * 3 * h],
                h_prev,
                hidden: h,
            };
            let h_next = &mut hout[span.clone()];
            if keep {
                for v in [&mut r, &mut z, &mut n, &mut ghn] {
                    v.resize(span.end, 0.0);
                }
                gates.forward(
                    h_next,
                    Some((
                        &mut r[span.clone()],
                        &mut z[span.clone()],
                        &mut n[span.clone()],
                        &mut ghn[span],
                    )),
                );
            } else {
                gates.forward(h_next, None);
            }
        }
    }
    let q = linear(&hout, m, h, &wt.w2, &p.b2, a);
    let last_start = offsets[offsets.len() - 1] * h;
    let last = hout[last_start..].to_vec();
    let tape = keep.then(|| AgentTape {
        shape: s,
        active: active.to_vec(),
        offsets,
        input: inputs.shared(),
        x,
        hin,
        hout,
        r,
        z,
        n,
        ghn,
    });
    (q, last, tape)
}

/// One time step's gate inputs for all rows.
struct GateRows<'a> {
    gi: &'a [f32],
    gh: &'a [f32],
    h_prev: &'a [f32],
    hidden: usize,
}

type Saved<'a> = (&'a mut [f32], &'a mut [f32], &'a mut [f32], &'a mut [f32]);

impl GateRows<'_> {
    /// h' = (1 - z) n + z h with r, z = sigmoid(gi + gh), n = tanh(gi_n + r gh_n).
    fn forward(&self, h_next: &mut [f32], saved: Option<Saved>) {
        match simd::active() {
            // SAFETY: `simd::active` never names a path the CPU lacks.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.forward_avx512(h_next, saved) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.forward_avx2(h_next, saved) },
            _ => self.forward_generic(h_next, saved),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    fn forward_avx512(&self, h_next: &mut [f32], saved: Option<Saved>) {
        self.forward_generic(h_next, saved)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn forward_avx2(&self, h_next: &mut [f32], saved: Option<Saved>) {
        self.forward_generic(h_next, saved)
    }

    #[inline(always)]
    fn forward_generic(&self, h_next: &mut [f32], mut saved: Option<Saved>) {
        let h = self.hidden;
        let rows = h_next.len() / h;
        for i in 0..rows {
            let gi = &self.gi[i * 3 * h..(i + 1) * 3 * h];
            let gh = &self.gh[i * 3 * h..(i + 1) * 3 * h];
            let hp = &self.h_prev[i * h..(i + 1) * h];
            let out = &mut h_next[i * h..(i + 1) * h];
            let (gi_r, rest) = gi.split_at(h);
            let (gi_z, gi_n) = rest.split_at(h);
            let (gh_r, rest) = gh.split_at(h);
            let (gh_z, gh_n) = rest.split_at(h);
            let span = i * h..(i + 1) * h;
            match saved.as_mut() {
                Some((sr, sz, sn, sg)) => {
                    let (sr, sz) = (&mut sr[span.clone()], &mut sz[span.clone()]);
                    let (sn, sg) = (&mut sn[span.clone()], &mut sg[span]);
                    for j in 0..h {
                        let r = sigmoid(gi_r[j] + gh_r[j]);
                        let z = sigmoid(gi_z[j] + gh_z[j]);
                        let n = tanh(r.mul_add(gh_n[j], gi_n[j]));
                        out[j] = z.mul_add(hp[j] - n, n);
                        sr[j] = r;
                        sz[j] = z;
                        sn[j] = n;
                        sg[j] = gh_n[j];
                    }
                }
                None => {
                    for j in 0..h {
                        let r = sigmoid(gi_r[j] + gh_r[j]);
                        let z = sigmoid(gi_z[j] + gh_z[j]);
                        let n = tanh(r.mul_add(gh_n[j], gi_n[j]));
                        out[j] = z.mul_add(hp[j] - n, n);
                    }
                }
            }
        }
    }
}

/// One time step of the backward gate pass: from dh (the gradient of h_t) to the
/// gradients of the input and recurrent pre-activations, and dh * z (the direct part
/// of the gradient of h_{t-1}).
struct GateGrads<'a> {
    r: &'a [f32],
    z: &'a [f32],
    n: &'a [f32],
    ghn: &'a [f32],
    h_prev: &'a [f32],
    hidden: usize,
}

impl GateGrads<'_> {
    fn backward(&self, dh: &[f32], dgi: &mut [f32], dgh: &mut [f32], dh_prev: &mut [f32]) {
        match simd::active() {
            // SAFETY: `simd::active` never names a path the CPU lacks.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.backward_avx512(dh, dgi, dgh, dh_prev) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.backward_avx2(dh, dgi, dgh, dh_prev) },
            _ => self.backward_generic(dh, dgi, dgh, dh_prev),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    fn backward_avx512(&self, dh: &[f32], dgi: &mut [f32], dgh: &mut [f32], dh_prev: &mut [f32]) {
        self.backward_generic(dh, dgi, dgh, dh_prev)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn backward_avx2(&self, dh: &[f32], dgi: &mut [f32], dgh: &mut [f32], dh_prev: &mut [f32]) {
        self.backward_generic(dh, dgi, dgh, dh_prev)
    }

    #[inline(always)]
    fn backward_generic(&self, dh: &[f32], dgi: &mut [f32], dgh: &mut [f32], dh_prev: &mut [f32]) {
        let h = self.hidden;
        let rows = dh.len() / h;
        for i in 0..rows {
            let span = i * h..(i + 1) * h;
            let (r, z, n) = (
                &self.r[span.clone()],
                &self.z[span.clone()],
                &self.n[span.clone()],
            );
            let (ghn, hp, g) = (
                &self.ghn[span.clone()],
                &self.h_prev[span.clone()],
                &dh[span.clone()],
            );
            let dhp = &mut dh_prev[span];
            let (di_r, rest) = dgi[i * 3 * h..(i + 1) * 3 * h].split_at_mut(h);
            let (di_z, di_n) = rest.split_at_mut(h);
            let (dh_r, rest) = dgh[i * 3 * h..(i + 1) * 3 * h].split_at_mut(h);
            let (dh_z, dh_n) = rest.split_at_mut(h);
            for j in 0..h {
                let (rj, zj, nj) = (r[j], z[j], n[j]);
                // h' = (1 - z) n + z h
                let dn = g[j] * (1.0 - zj);
                let dz = g[j] * (hp[j] - nj);
                dhp[j] = g[j] * zj;
                // n = tanh(a), a = gi_n + r gh_n
                let da = dn * nj.mul_add(-nj, 1.0);
                di_n[j] = da;
                dh_n[j] = da * rj;
                let dr = da * ghn[j];
                let dar = dr * rj * (1.0 - rj);
                let daz = dz * zj * (1.0 - zj);
                di_r[j] = dar;
                dh_r[j] = dar;
                di_z[j] = daz;
                dh_z[j] = daz;
            }
        }
    }
}

/// Rows of consecutive steps that the passes treat as one chunk (`step_chunks`): the
/// forward pass computes a chunk's input projections just before the recurrence reaches
/// them, the backward pass turns a chunk's gate gradients into weight gradients as soon
/// as it is through them. Small enough that a chunk's arrays (~3.6 KB a row on QMIX's
/// sizes) stay in a core's L2 cache, deep enough for those products to run at full speed.
const CHUNK_ROWS: usize = 256;

/// Consecutive steps and the rows they hold (`base .. base + rows` of the packed arrays).
struct StepChunk {
    steps: std::ops::Range<usize>,
    base: usize,
    rows: usize,
}

/// Consecutive steps grouped into chunks of at most `capacity` rows (one step at least:
/// `capacity` must hold the widest step), in order.
fn step_chunks(offsets: &[usize], active: &[usize], capacity: usize) -> Vec<StepChunk> {
    let mut chunks = Vec::new();
    let mut first = 0;
    while first < active.len() {
        let base = offsets[first];
        let mut end = first + 1;
        while end < active.len() && offsets[end] + active[end] - base <= capacity {
            end += 1;
        }
        let rows = offsets[end - 1] + active[end - 1] - base;
        chunks.push(StepChunk {
            steps: first..end,
            base,
            rows,
        });
        first = end;
    }
    chunks
}

/// Gradients of all parameters from dL/dQ [M, A] (laid out as `forward` returned Q),
/// accumulated into `grads` (so that the parts of a split batch can share one).
///
/// The pass goes back through time in chunks of consecutive steps (at least one step,
/// at most `CHUNK_ROWS` rows unless one step is wider): the gate gradients of a chunk's steps go into
/// chunk-sized buffers, and once the chunk is done they give the chunk's part of every
/// weight gradient and of the input layer's. Whole-batch arrays of gate gradients
/// (megabytes, written once and read back from memory) are never formed.
pub fn backward(p: &AgentParams, tape: &AgentTape, dq: &[f32], grads: &mut AgentParams) {
    backward_in_chunks(p, tape, dq, grads, CHUNK_ROWS);
}

/// `backward` with chunks of about `chunk_rows` rows (the tests vary it).
fn backward_in_chunks(
    p: &AgentParams,
    tape: &AgentTape,
    dq: &[f32],
    grads: &mut AgentParams,
    chunk_rows: usize,
) {
    let s = tape.shape;
    p.check(s);
    grads.check(s);
    let (d, h, a) = (s.input, s.hidden, s.actions);
    let rows = tape.active[0];
    let m = tape.x.len() / h;
    assert_eq!(dq.len(), m * a, "dq is [rows of all steps, actions]");
    // Output layer: dW2, db2.
    linear_grads(dq, &tape.hout, m, h, a, &mut grads.w2, &mut grads.b2);
    // Back through time: dh carries the gradient of h_t from the steps after t. Rows
    // whose sequence ends at t have nothing after them: their part of dh is still zero
    // (going backwards the active rows only grow, so no step has written it).
    let mut dh = vec![0f32; rows * h];
    let mut dh_prev = vec![0f32; rows * h];
    let chunks = step_chunks(&tape.offsets, &tape.active, chunk_rows.max(rows));
    let widest = chunks.iter().map(|c| c.rows).max().unwrap_or(0);
    let mut dgi = vec![0f32; widest * 3 * h];
    let mut dgh = vec![0f32; widest * 3 * h];
    let mut dx = vec![0f32; widest * h];
    for chunk in chunks.iter().rev() {
        let (base, mc) = (chunk.base, chunk.rows);
        for t in chunk.steps.clone().rev() {
            let (o, k) = (tape.offsets[t], tape.active[t]);
            let span = o * h..(o + k) * h;
            // dh_t += dQ_t W2, the gradient reaching h_t from its own Q_t.
            gemm(
                (k, a, h),
                &dq[o * a..(o + k) * a],
                (a, 1),
                &p.w2,
                (h, 1),
                1.0,
                &mut dh[..k * h],
                h,
            );
            let gates = GateGrads {
                r: &tape.r[span.clone()],
                z: &tape.z[span.clone()],
                n: &tape.n[span.clone()],
                ghn: &tape.ghn[span.clone()],
                h_prev: &tape.hin[span],
                hidden: h,
            };
            let local = (o - base) * 3 * h..(o - base + k) * 3 * h;
            gates.backward(
                &dh[..k * h],
                &mut dgi[local.clone()],
                &mut dgh[local.clone()],
                &mut dh_prev[..k * h],
            );
            // dh_{t-1} = dh z + dGH_t W_hh
            gemm(
                (k, 3 * h, h),
                &dgh[local],
                (3 * h, 1),
                &p.w_hh,
                (h, 1),
                1.0,
                &mut dh_prev[..k * h],
                h,
            );
            std::mem::swap(&mut dh, &mut dh_prev);
        }
        // The chunk's rows base..base + mc: every weight gradient and the input layer's.
        let rows_h = base * h..(base + mc) * h;
        let (dgi_c, dgh_c) = (&dgi[..mc * 3 * h], &dgh[..mc * 3 * h]);
        let hin = &tape.hin[rows_h.clone()];
        linear_grads(dgh_c, hin, mc, h, 3 * h, &mut grads.w_hh, &mut grads.b_hh);
        let x = &tape.x[rows_h];
        linear_grads(dgi_c, x, mc, h, 3 * h, &mut grads.w_ih, &mut grads.b_ih);
        let dx_c = &mut dx[..mc * h];
        gemm(
            (mc, 3 * h, h),
            dgi_c,
            (3 * h, 1),
            &p.w_ih,
            (h, 1),
            0.0,
            dx_c,
            h,
        );
        for (g, &x) in dx_c.iter_mut().zip(x) {
            if x <= 0.0 {
                *g = 0.0;
            }
        }
        let input = &tape.input[base * d..(base + mc) * d];
        linear_grads(dx_c, input, mc, d, h, &mut grads.w1, &mut grads.b1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    const SHAPE: AgentShape = AgentShape {
        input: 5,
        hidden: 16,
        actions: 4,
    };

    fn random(len: usize, scale: f32, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<f32> {
        (0..len).map(|_| rng.random_range(-scale..scale)).collect()
    }

    fn params(rng: &mut rand_chacha::ChaCha8Rng) -> AgentParams {
        let z = AgentParams::zeros(SHAPE);
        let f = |v: &[f32], rng: &mut rand_chacha::ChaCha8Rng| random(v.len(), 0.5, rng);
        AgentParams {
            w1: f(&z.w1, rng),
            b1: f(&z.b1, rng),
            w_ih: f(&z.w_ih, rng),
            w_hh: f(&z.w_hh, rng),
            b_ih: f(&z.b_ih, rng),
            b_hh: f(&z.b_hh, rng),
            w2: f(&z.w2, rng),
            b2: f(&z.b2, rng),
        }
    }

    /// The network written out one row and one step at a time in f64.
    fn slow_forward(p: &AgentParams, steps: usize, rows: usize, input: &[f32]) -> Vec<f64> {
        let AgentShape {
            input: d,
            hidden: h,
            actions: a,
        } = SHAPE;
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let mut q = vec![0f64; steps * rows * a];
        for r in 0..rows {
            let mut hid = vec![0f64; h];
            for t in 0..steps {
                let row = &input[(t * rows + r) * d..(t * rows + r + 1) * d];
                let x: Vec<f64> = (0..h)
                    .map(|j| {
                        let v = p.b1[j] as f64
                            + (0..d)
                                .map(|k| (p.w1[j * d + k] * row[k]) as f64)
                                .sum::<f64>();
                        v.max(0.0)
                    })
                    .collect();
                let lin = |w: &[f32], b: &[f32], v: &[f64], g: usize| -> f64 {
                    b[g] as f64 + (0..h).map(|k| w[g * h + k] as f64 * v[k]).sum::<f64>()
                };
                let new: Vec<f64> = (0..h)
                    .map(|j| {
                        let rg = sig(lin(&p.w_ih, &p.b_ih, &x, j) + lin(&p.w_hh, &p.b_hh, &hid, j));
                        let zg =
                            sig(lin(&p.w_ih, &p.b_ih, &x, h + j)
                                + lin(&p.w_hh, &p.b_hh, &hid, h + j));
                        let ng = (lin(&p.w_ih, &p.b_ih, &x, 2 * h + j)
                            + rg * lin(&p.w_hh, &p.b_hh, &hid, 2 * h + j))
                        .tanh();
                        (1.0 - zg) * ng + zg * hid[j]
                    })
                    .collect();
                hid = new;
                for k in 0..a {
                    q[(t * rows + r) * a + k] = p.b2[k] as f64
                        + (0..h).map(|j| p.w2[k * h + j] as f64 * hid[j]).sum::<f64>();
                }
            }
        }
        q
    }

    #[test]
    fn forward_equals_the_step_by_step_network() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let p = params(&mut rng);
        let (steps, rows) = (7, 3);
        let input = random(steps * rows * SHAPE.input, 1.0, &mut rng);
        let (q, last, tape) = forward(SHAPE, &p, steps, rows, &input, None, true);
        let want = slow_forward(&p, steps, rows, &input);
        for (g, w) in q.iter().zip(&want) {
            assert!((*g as f64 - w).abs() < 2e-5, "{g} vs {w}");
        }
        let tape = tape.expect("kept");
        assert_eq!(
            &tape.hout[(steps - 1) * rows * SHAPE.hidden..],
            last.as_slice()
        );
        // Without the tape the values are the same.
        let (q2, _, none) = forward(SHAPE, &p, steps, rows, &input, None, false);
        assert!(none.is_none());
        assert_eq!(q, q2);
    }

    #[test]
    fn continuing_from_a_hidden_state_equals_one_long_run() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let p = params(&mut rng);
        let (steps, rows) = (6, 2);
        let input = random(steps * rows * SHAPE.input, 1.0, &mut rng);
        let (q, _, _) = forward(SHAPE, &p, steps, rows, &input, None, false);
        let cut = 4 * rows * SHAPE.input;
        let (q1, h1, _) = forward(SHAPE, &p, 4, rows, &input[..cut], None, false);
        let (q2, _, _) = forward(SHAPE, &p, 2, rows, &input[cut..], Some(&h1), false);
        let joined: Vec<f32> = q1.into_iter().chain(q2).collect();
        assert_eq!(q, joined);
    }

    /// Every parameter's gradient of L = sum(c * Q) against central differences of the
    /// f64 reference.
    #[test]
    fn gradients_equal_finite_differences() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let p = params(&mut rng);
        let (steps, rows) = (5, 2);
        let input = random(steps * rows * SHAPE.input, 1.0, &mut rng);
        let c = random(steps * rows * SHAPE.actions, 1.0, &mut rng);
        let (_, _, tape) = forward(SHAPE, &p, steps, rows, &input, None, true);
        let mut grads = AgentParams::zeros(SHAPE);
        backward(&p, &tape.expect("kept"), &c, &mut grads);
        let loss = |p: &AgentParams| -> f64 {
            slow_forward(p, steps, rows, &input)
                .iter()
                .zip(&c)
                .map(|(q, &c)| q * c as f64)
                .sum()
        };
        let eps = 1e-3f32;
        let names = ["w1", "b1", "w_ih", "w_hh", "b_ih", "b_hh", "w2", "b2"];
        for (which, name) in names.iter().enumerate() {
            let len = grads.parts()[which].len();
            for idx in (0..len).step_by(len.div_ceil(12)) {
                let nudge = |delta: f32| {
                    let mut q = p.clone();
                    let slot = match which {
                        0 => &mut q.w1,
                        1 => &mut q.b1,
                        2 => &mut q.w_ih,
                        3 => &mut q.w_hh,
                        4 => &mut q.b_ih,
                        5 => &mut q.b_hh,
                        6 => &mut q.w2,
                        _ => &mut q.b2,
                    };
                    slot[idx] += delta;
                    loss(&q)
                };
                let numeric = (nudge(eps) - nudge(-eps)) / (2.0 * eps as f64);
                let got = grads.parts()[which][idx] as f64;
                assert!(
                    (got - numeric).abs() < 2e-3 * (1.0 + numeric.abs()),
                    "d{name}[{idx}]: kernel {got}, finite differences {numeric}"
                );
            }
        }
    }

    /// Both passes in chunks of any size (one step each, a few steps, all of them) give
    /// the same utilities, last hidden state and gradients, on packed sequences whose chunks start and end at
    /// steps with different numbers of rows.
    #[test]
    fn chunks_of_steps_do_not_change_the_results() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let p = params(&mut rng);
        let active = [6, 6, 5, 5, 5, 3, 3, 2, 2, 2, 1];
        let m: usize = active.iter().sum();
        let input = random(m * SHAPE.input, 1.0, &mut rng);
        let h0 = random(active[0] * SHAPE.hidden, 0.5, &mut rng);
        let dq = random(m * SHAPE.actions, 1.0, &mut rng);
        let wt = Transposed::of(&p, SHAPE);
        let run = |chunk_rows: usize| {
            let steps = (&active[..], chunk_rows);
            let (q, last, tape) =
                forward_in_chunks(SHAPE, &p, &wt, steps, Input::Slice(&input), Some(&h0), true);
            let mut g = AgentParams::zeros(SHAPE);
            backward_in_chunks(&p, &tape.expect("kept"), &dq, &mut g, chunk_rows);
            (q, last, g)
        };
        let (q_whole, last_whole, whole) = run(10_000);
        for chunk_rows in [1, 7, 11, 12, 23] {
            let (q, last, chunked) = run(chunk_rows);
            for (got, want) in q.iter().chain(&last).zip(q_whole.iter().chain(&last_whole)) {
                assert!(
                    (got - want).abs() <= 1e-6 * (1.0 + want.abs()),
                    "forward in chunks of {chunk_rows} rows: {got} against {want}"
                );
            }
            for (got, want) in chunked.parts().iter().zip(whole.parts()) {
                for (g, w) in got.iter().zip(want) {
                    assert!(
                        (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                        "chunks of {chunk_rows} rows: {g} against {w}"
                    );
                }
            }
        }
        // (One chunk against finite differences: `gradients_equal_finite_differences`.)
        // A zero gradient would make the comparison vacuous.
        assert!(whole.parts().iter().all(|g| g.iter().any(|&v| v != 0.0)));
    }

    /// Packed sequences (longest first) give the dense run's Q on every real cell and its
    /// last step's hidden state, and the same gradients when dL/dQ is zero past each
    /// sequence's end (the loss masks those cells), with and without an initial state.
    #[test]
    fn packed_sequences_equal_the_dense_run_on_their_steps() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let p = params(&mut rng);
        let (d, h, a) = (SHAPE.input, SHAPE.hidden, SHAPE.actions);
        let lens = [6usize, 4, 4, 1];
        let (steps, rows) = (6, lens.len());
        let active: Vec<usize> = (0..steps)
            .map(|t| lens.iter().filter(|&&l| l > t).count())
            .collect();
        assert_eq!(active, vec![4, 3, 3, 3, 1, 1]);
        let input = random(steps * rows * d, 1.0, &mut rng);
        let c = random(steps * rows * a, 1.0, &mut rng);
        let h0 = random(rows * h, 0.5, &mut rng);
        let mut cells = Vec::new();
        let (mut packed_in, mut packed_c, mut c_masked) = (Vec::new(), Vec::new(), c.clone());
        for t in 0..steps {
            for (r, &len) in lens.iter().enumerate() {
                let i = t * rows + r;
                if len > t {
                    cells.push(i);
                    packed_in.extend_from_slice(&input[i * d..(i + 1) * d]);
                    packed_c.extend_from_slice(&c[i * a..(i + 1) * a]);
                } else {
                    c_masked[i * a..(i + 1) * a].fill(0.0);
                }
            }
        }
        for start in [None, Some(h0.as_slice())] {
            let (qd, _, dense) = forward(SHAPE, &p, steps, rows, &input, start, true);
            let (qp, last, packed) = forward_packed(SHAPE, &p, &active, &packed_in, start, true);
            assert_eq!(qp.len(), cells.len() * a);
            for (j, &i) in cells.iter().enumerate() {
                for k in 0..a {
                    let (got, want) = (qp[j * a + k], qd[i * a + k]);
                    assert!((got - want).abs() <= 1e-6, "cell {i}: {got} vs {want}");
                }
            }
            // The one row still running at the last step is sequence 0.
            assert_eq!(last.len(), h);
            let (_, dense_last, _) = forward(SHAPE, &p, steps, rows, &input, start, false);
            for (g, w) in last.iter().zip(&dense_last[..h]) {
                assert!((g - w).abs() <= 1e-6);
            }
            let (mut gd, mut gp) = (AgentParams::zeros(SHAPE), AgentParams::zeros(SHAPE));
            backward(&p, &dense.expect("kept"), &c_masked, &mut gd);
            backward(&p, &packed.expect("kept"), &packed_c, &mut gp);
            for (which, (w, g)) in gd.parts().iter().zip(gp.parts()).enumerate() {
                for (w, g) in w.iter().zip(g) {
                    assert!(
                        (w - g).abs() <= 1e-5 * (1.0 + w.abs()),
                        "part {which}: dense {w}, packed {g}"
                    );
                }
            }
            assert!(gp.w_hh.iter().any(|&g| g != 0.0));
        }
    }

    #[test]
    #[should_panic(expected = "must not increase")]
    fn packed_rows_must_come_longest_first() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let p = params(&mut rng);
        let input = random(3 * SHAPE.input, 1.0, &mut rng);
        let _ = forward_packed(SHAPE, &p, &[1, 2], &input, None, false);
    }

    /// The actor keeps transposed weights across steps; ones made for another network
    /// shape are refused rather than read out of bounds or silently misread.
    #[test]
    #[should_panic(expected = "another shape")]
    fn transposes_of_another_shape_are_refused() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let p = params(&mut rng);
        // The same input and hidden sizes, another action count.
        let other = AgentShape {
            actions: SHAPE.actions + 1,
            ..SHAPE
        };
        let q = AgentParams::zeros(other);
        let wt = Transposed::of(&q, other);
        let input = random(2 * SHAPE.input, 1.0, &mut rng);
        let _ = forward_with(SHAPE, &p, &wt, &[2], &input, None, false);
    }

    #[test]
    fn gradients_accumulate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        let p = params(&mut rng);
        let input = random(3 * 2 * SHAPE.input, 1.0, &mut rng);
        let c = random(3 * 2 * SHAPE.actions, 1.0, &mut rng);
        let (_, _, tape) = forward(SHAPE, &p, 3, 2, &input, None, true);
        let tape = tape.expect("kept");
        let mut once = AgentParams::zeros(SHAPE);
        backward(&p, &tape, &c, &mut once);
        let mut twice = AgentParams::zeros(SHAPE);
        backward(&p, &tape, &c, &mut twice);
        backward(&p, &tape, &c, &mut twice);
        for (o, t) in once.parts().iter().zip(twice.parts()) {
            for (o, t) in o.iter().zip(t) {
                assert!((2.0 * o - t).abs() <= 1e-6 * (1.0 + t.abs()));
            }
        }
        assert!(
            once.w_hh.iter().any(|&g| g != 0.0),
            "the recurrence has a gradient"
        );
    }
}
