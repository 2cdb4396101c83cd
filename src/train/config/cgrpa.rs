//! CGRPA's settings (the loss terms themselves are in `learn::cgrpa` and the fused
//! kernel).
//!
//! Defaults: lambda = 0.5 is the paper's table; T = 1, alpha = 0.1, beta = 0.1 and
//! pg_coef = 0 are the project's (the paper gives no numbers for them). beta was 0.01
//! until the sensitivity study (docs/history/results.md, "Can CGRPA change learning at all?"):
//! on 5m_vs_6m at 1M env steps beta 0.1 beats QMIX over five seeds each where 0.01 could
//! not be told from it; runs record the beta they used. `cl-marl` and `qmix+cgrpa` read
//! the KL on the availability-aware group policy (`CL_MARL_KL`, chosen by a screen whose
//! rule was written before its runs); the struct's own default keeps the living mean,
//! what a run's config without the field meant.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CgrpaVariant {
    /// The paper: mixer-based counterfactual baseline under a softmax policy, KL to the
    /// group policy.
    Paper,
    /// The authors' code: A_i = Q_i(u_i) - mean_j Q_j(u_i) (masked here).
    ReferenceCode,
    /// Plain QMIX / VDN.
    Off,
}

/// How the group policy pi_g of the KL term averages the agents' policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroupPolicy {
    /// The mean over the living agents (the project's first reading of the paper). Under
    /// SMAC's masks an attack is available only to the agents in range of its target, so
    /// this mean under-weights it and the KL pushes those agents away from attacking
    /// (docs/training.md, "CGRPA's KL under SMAC's action masks").
    #[default]
    LivingMean,
    /// For each action, the mean over the living agents for which it is available: an
    /// action no other agent can take is weighted by its own agent's policy alone.
    Available,
}

/// Which parameters each loss term trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CgrpaLosses {
    /// One loss, TD plus beta KL plus the policy-gradient term, trains every network
    /// (the project's reading).
    #[default]
    Joint,
    /// Algorithm 2 as written: the TD loss trains the mixer alone (the agents' utilities
    /// enter Q_tot detached), the policy loss (beta KL plus pg_coef times the policy
    /// gradient) trains the agents alone. Needs pg_coef > 0, else the agents would learn
    /// from the KL term only; runs on libtorch's ops.
    Split,
}

/// What pi_i, the policy the KL term, the policy gradient and the counterfactual baseline
/// read, is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicySource {
    /// softmax(Q_i / T) over the available actions (the project's first reading): the
    /// KL's gradient reaches Q_i and can reorder its greedy action.
    #[default]
    SoftmaxQ,
    /// A network of its own (Algorithm 2's {Q_i, pi_i}): the agent network's shape, its
    /// logits over the available actions; trained by the KL and policy-gradient terms
    /// alone (it enters the advantage detached), so nothing of it reaches Q_i but through
    /// the advantage's value. Runs on libtorch's ops.
    Network,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetArgmax {
    Online,
    Target,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CgrpaConfig {
    pub variant: CgrpaVariant,
    pub lambda: f64,
    pub temperature: f64,
    pub alpha: f64,
    pub beta: f64,
    pub pg_coef: f64,
    pub detach_advantage: bool,
    pub target_argmax: TargetArgmax,
    pub kl_epsilon: f64,
    /// The KL term's group policy (a run without the field used the living mean).
    pub group_policy: GroupPolicy,
    /// Which networks each loss term trains (a run without the field: one joint loss).
    pub losses: CgrpaLosses,
    /// What pi_i is (a run without the field: the softmax of the utilities).
    pub policy: PolicySource,
}

impl Default for CgrpaConfig {
    fn default() -> Self {
        CgrpaConfig {
            variant: CgrpaVariant::Off,
            lambda: 0.5,
            temperature: 1.0,
            alpha: 0.1,
            beta: 0.1,
            pg_coef: 0.0,
            detach_advantage: false,
            target_argmax: TargetArgmax::Online,
            kl_epsilon: 1e-8,
            group_policy: GroupPolicy::LivingMean,
            losses: CgrpaLosses::Joint,
            policy: PolicySource::SoftmaxQ,
        }
    }
}

/// How a method reads CGRPA's KL term: its weight, its group policy and what pi_i is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KlReading {
    pub beta: f64,
    pub group_policy: GroupPolicy,
    pub policy: PolicySource,
}

impl KlReading {
    pub fn apply(self, c: &mut CgrpaConfig) {
        c.beta = self.beta;
        c.group_policy = self.group_policy;
        c.policy = self.policy;
    }
}

/// `cl-marl`'s KL reading (and `qmix+cgrpa`'s, CGRPA without the curriculum), frozen
/// by the screen whose rule docs/results.md wrote before its runs ("CL-MARL's default:
/// the rule, written before its screen"): beta 0.1 on the availability-aware group
/// policy, pi_i the softmax of Q, the highest mean of the six candidates, tied within
/// the rule's 0.05 with beta 0 on the living mean and chosen by the rule's tie-break.
/// The other candidates are `cl-marl` with `--set` of these fields. Set here,
/// not in `CgrpaConfig::default`, whose values are what a run's config read without a
/// field meant when it was written.
pub const CL_MARL_KL: KlReading = KlReading {
    beta: 0.1,
    group_policy: GroupPolicy::Available,
    policy: PolicySource::SoftmaxQ,
};

impl CgrpaConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.temperature <= 0.0 {
            return Err(format!(
                "cgrpa.temperature must be positive, got {}",
                self.temperature
            ));
        }
        if self.kl_epsilon <= 0.0 {
            return Err("cgrpa.kl_epsilon must be positive".into());
        }
        if self.losses == CgrpaLosses::Split
            && self.variant == CgrpaVariant::Paper
            && self.pg_coef <= 0.0
        {
            return Err(
                "cgrpa.losses = \"split\" trains the agents by the policy loss alone: set \
                 cgrpa.pg_coef > 0 (cl-marl-paper uses 1), or the agents learn from the KL \
                 term only"
                    .into(),
            );
        }
        if self.policy == PolicySource::Network && self.variant != CgrpaVariant::Paper {
            return Err(
                "cgrpa.policy = \"network\" is a policy for the paper variant's KL, policy \
                 gradient and baseline: set cgrpa.variant = \"paper\" (the reference variant \
                 reads no policy)"
                    .into(),
            );
        }
        Ok(())
    }
}
