//! Grasp-specific parts of the upper level π_u.
//!
//! **The ICP gate** (`gating.icp_type_margin` = m ≥ 0, not the paper): Eq. 18 scores a candidate
//! i by E[CGP-UCB(s_i, ω)] + γ·d_ICP,i, so a grasp type whose parts match the scene clearly worse
//! can still win when its reward model's term is high enough (a wrong type that lifts some
//! objects well). The gate lets only candidates with γ·(max_j d_ICP,j − d_ICP,i) ≤ m compete;
//! the score is unchanged among them. m = 0 keeps the prior's best match(es) only; m → ∞ is
//! Eq. 18 alone.

use prefhrl_protocol::Candidates;

/// Which of the first `cands.n` candidates may compete under the ICP gate with margin `margin`
/// (score units) and γ = `gamma`: `None` when the gate is off (`margin` < 0), else one flag per
/// candidate, true iff γ·(max_j d_ICP,j − d_ICP,i) ≤ margin over the candidates of options
/// below `n_options` (and of the forced option only, when the scene forces one).
pub fn icp_gate(cands: &Candidates, n_options: usize, gamma: f64, margin: f64) -> Option<Vec<bool>> {
    if margin < 0.0 {
        return None;
    }
    let items = &cands.items[..(cands.n as usize).min(cands.items.len())];
    let counts = |c: &&prefhrl_protocol::Candidate| (c.option as usize) < n_options && cands.forced().is_none_or(|f| c.option == f);
    let best = items.iter().filter(counts).map(|c| c.d_icp).fold(f64::NEG_INFINITY, f64::max);
    Some(items.iter().map(|c| gamma * (best - c.d_icp) <= margin).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use prefhrl_protocol::{Message, NOT_FORCED};

    fn cands(d: &[(u32, f64)]) -> Box<Candidates> {
        let mut c = Candidates::boxed_zeroed();
        c.forced_option = NOT_FORCED;
        c.n = d.len() as u32;
        for (item, &(k, di)) in c.items.iter_mut().zip(d) {
            item.option = k;
            item.d_icp = di;
        }
        c
    }

    #[test]
    fn the_gate_keeps_exactly_the_candidates_within_the_margin_of_the_best_prior() {
        // γ = 10: gaps to the best (−1.0) are 0, 5 and 20 score units.
        let c = cands(&[(0, -1.5), (1, -1.0), (2, -3.0)]);
        assert_eq!(icp_gate(&c, 3, 10.0, -1.0), None);
        assert_eq!(icp_gate(&c, 3, 10.0, 0.0), Some(vec![false, true, false]));
        assert_eq!(icp_gate(&c, 3, 10.0, 5.0), Some(vec![true, true, false]));
        assert_eq!(icp_gate(&c, 3, 10.0, 20.0), Some(vec![true, true, true]));
        // An option beyond the task's does not set the best.
        let c = cands(&[(0, -1.5), (7, 0.0)]);
        assert_eq!(icp_gate(&c, 3, 10.0, 0.0).map(|g| g[0]), Some(true));
    }

    /// In a forced scene the best prior is the forced option's: its best candidate passes the
    /// gate though another option matches better (the other option is excluded by the forcing).
    #[test]
    fn a_forced_scene_gates_among_its_own_option() {
        let mut c = cands(&[(0, -4.0), (0, -5.0), (1, -1.0)]);
        c.forced_option = 0;
        let g = icp_gate(&c, 3, 10.0, 0.0).unwrap();
        assert_eq!((g[0], g[1]), (true, false));
    }
}
