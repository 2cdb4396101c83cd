//! The terms CGRPA hands the loss, computed by the learner with libtorch's ops or by
//! `fused_cgrpa` with the CPU kernels: both give a `CgrpaTerms` (settings:
//! `config::cgrpa`).

use tch::Tensor;

/// CGRPA's terms for one set of utilities. Shapes: q_all [N, n, A], avail [N, n, A],
/// chosen [N, n], states [N, S], q_tot [N].
pub struct CgrpaTerms {
    /// A_i [N, n] (zero for dead agents).
    pub advantage: Tensor,
    /// KL(pi_i || pi_g) [N, n] (zero for dead agents).
    pub kl: Tensor,
    /// log pi_i [N, n, A] (paper variant).
    pub log_pi: Option<Tensor>,
    pub alive: Tensor,
}
