//! Where the targets of the context-parameter GPs come from: the outcome reward model, or — for
//! the reference learner only — the true reward.
//!
//! The paper's learner fits p(R | D_k, s, ω) to R̄(o_i), the outcome model's posterior-mean
//! reward of every outcome (the [`RewardTable`] the orm publishes after each outcome), and never
//! sees the true reward. `gating.true_reward_targets = true` makes the reference learner of the
//! results tables ("ours given the true reward"): the same machine with every R̄(o_i) replaced by
//! R(τ_i) from physics' [`GroundTruth`] (both tasks; the grasp reward needs the contact counts,
//! which the outcome does not carry). That is the one place gating reads GroundTruth, and it is
//! fenced here: with [`TargetSource::Model`] gating does not subscribe to GroundTruth at all.

use std::borrow::Cow;
use std::collections::BTreeMap;

use prefhrl_protocol::RewardTable;

/// The source of the GP targets of a run.
#[derive(Debug, Clone, PartialEq)]
pub enum TargetSource {
    /// The paper's learner: targets R̄(o_i) from the outcome model's RewardTable.
    Model,
    /// The reference learner (`gating.true_reward_targets`): targets R(τ_i) from GroundTruth.
    TrueReward(TrueRewards),
}

/// The true rewards the reference learner holds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrueRewards {
    /// R(τ_e) of episodes not yet integrated, from GroundTruth(e).
    pending: BTreeMap<u64, f64>,
    /// R(τ_i) of the integrated episodes, in episode order.
    integrated: Vec<f64>,
}

impl TargetSource {
    /// `true_reward_targets` = `gating.true_reward_targets`.
    pub fn new(true_reward_targets: bool) -> Self {
        if true_reward_targets { TargetSource::TrueReward(TrueRewards::default()) } else { TargetSource::Model }
    }

    /// Whether gating needs GroundTruth messages.
    pub fn reads_ground_truth(&self) -> bool {
        matches!(self, TargetSource::TrueReward(_))
    }

    /// Takes R(τ_e) from GroundTruth(e); ignored by [`TargetSource::Model`] and for episodes
    /// already integrated (a replayed message).
    pub fn on_ground_truth(&mut self, episode: u64, true_reward: f64, integrated: u64) {
        if let TargetSource::TrueReward(t) = self
            && episode >= integrated
        {
            t.pending.insert(episode, true_reward);
        }
    }

    /// Whether episode e's target is at hand (the reference learner waits for GroundTruth(e)).
    pub fn ready(&self, episode: u64) -> bool {
        match self {
            TargetSource::Model => true,
            TargetSource::TrueReward(t) => t.pending.contains_key(&episode),
        }
    }

    /// The targets with episode e integrated: the orm's `table` as it is, or (reference learner)
    /// a copy whose means are the true rewards of episodes 0..=e. Call once per episode, in
    /// order, after [`ready`](Self::ready) said yes.
    pub fn targets<'t>(&mut self, episode: u64, table: &'t RewardTable) -> Cow<'t, RewardTable> {
        match self {
            TargetSource::Model => Cow::Borrowed(table),
            TargetSource::TrueReward(t) => {
                let r = t.pending.remove(&episode).unwrap_or(f64::NAN);
                t.integrated.push(r);
                let mut replaced = *table;
                let n = t.integrated.len().min(replaced.mean.len());
                replaced.mean[..n].copy_from_slice(&t.integrated[..n]);
                Cow::Owned(replaced)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_protocol::Message as _;

    #[test]
    fn the_model_passes_the_table_through_and_reads_no_truth() {
        let mut s = TargetSource::new(false);
        assert!(!s.reads_ground_truth() && s.ready(7));
        let mut t = RewardTable::boxed_zeroed();
        t.mean[0] = 0.25;
        s.on_ground_truth(0, 9.0, 0);
        assert!(matches!(s.targets(0, &t), Cow::Borrowed(b) if b.mean[0] == 0.25));
    }

    #[test]
    fn the_reference_waits_for_ground_truth_and_replaces_every_mean() {
        let mut s = TargetSource::new(true);
        assert!(s.reads_ground_truth() && !s.ready(0));
        let mut t = RewardTable::boxed_zeroed();
        t.mean[..2].copy_from_slice(&[0.5, 0.6]);
        s.on_ground_truth(1, 2.0, 0);
        s.on_ground_truth(0, 1.0, 0);
        assert!(s.ready(0));
        assert_eq!(s.targets(0, &t).mean[..2], [1.0, 0.6]);
        assert_eq!(s.targets(1, &t).mean[..2], [1.0, 2.0]);
        s.on_ground_truth(0, 5.0, 2); // replayed, already integrated
        assert!(!s.ready(0));
    }
}
