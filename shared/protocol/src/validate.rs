//! Receipt checks: a message that fails them is counted, logged and dropped by the runtime,
//! never handed to a state machine.

use crate::*;

/// What is wrong with a received message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("{topic}: header says topic {found}, expected {expected}")]
    WrongTopic { topic: &'static str, found: u32, expected: u32 },
    #[error("{topic}: message of run {found:#x}, this run is {expected:#x}")]
    WrongRun { topic: &'static str, found: u64, expected: u64 },
    #[error("{topic}: unknown sender id {sender}")]
    UnknownSender { topic: &'static str, sender: u32 },
    #[error("{topic}.{field}: length {len} out of range 0..={max}")]
    LengthOutOfRange { topic: &'static str, field: &'static str, len: u64, max: u64 },
    #[error("{topic}.{field}[{index}]: non-finite value {value}")]
    NonFinite { topic: &'static str, field: &'static str, index: usize, value: f64 },
    #[error("{topic}.{field}: unknown option index {option} (run has {n_options} options)")]
    UnknownOption { topic: &'static str, field: &'static str, option: u32, n_options: u32 },
    #[error("{topic}.{field}: invalid value {value}")]
    InvalidValue { topic: &'static str, field: &'static str, value: f64 },
}

/// The run's dimensions a message is checked against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Validator {
    pub run_id: u64,
    /// K.
    pub n_options: u32,
    /// dim s.
    pub context_len: u32,
    /// dim ω.
    pub omega_len: u32,
    /// dim o.
    pub outcome_len: u32,
}

fn finite(topic: &'static str, field: &'static str, xs: &[f64]) -> Result<(), ProtocolError> {
    match xs.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        Some((index, &value)) => Err(ProtocolError::NonFinite { topic, field, index, value }),
        None => Ok(()),
    }
}

fn positive(topic: &'static str, field: &'static str, xs: &[f64]) -> Result<(), ProtocolError> {
    match xs.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
        Some(&value) => Err(ProtocolError::InvalidValue { topic, field, value }),
        None => Ok(()),
    }
}

fn finite32(topic: &'static str, field: &'static str, pts: &[[f32; 3]]) -> Result<(), ProtocolError> {
    for (i, p) in pts.iter().enumerate() {
        for &c in p {
            if !c.is_finite() {
                return Err(ProtocolError::NonFinite { topic, field, index: i, value: c as f64 });
            }
        }
    }
    Ok(())
}

fn len_eq(topic: &'static str, field: &'static str, len: u32, want: u32) -> Result<usize, ProtocolError> {
    if len != want {
        return Err(ProtocolError::LengthOutOfRange { topic, field, len: len as u64, max: want as u64 });
    }
    Ok(len as usize)
}

fn len_le(topic: &'static str, field: &'static str, len: u64, max: usize) -> Result<usize, ProtocolError> {
    if len as usize > max || len > max as u64 {
        return Err(ProtocolError::LengthOutOfRange { topic, field, len, max: max as u64 });
    }
    Ok(len as usize)
}

impl Validator {
    fn header(&self, topic: Topic, h: &Header) -> Result<(), ProtocolError> {
        let name = topic.name();
        if h.topic != topic as u32 {
            return Err(ProtocolError::WrongTopic { topic: name, found: h.topic, expected: topic as u32 });
        }
        if h.run_id != self.run_id {
            return Err(ProtocolError::WrongRun { topic: name, found: h.run_id, expected: self.run_id });
        }
        if ProcessId::from_u32(h.sender).is_none() {
            return Err(ProtocolError::UnknownSender { topic: name, sender: h.sender });
        }
        Ok(())
    }

    fn option(&self, topic: &'static str, field: &'static str, option: u32) -> Result<(), ProtocolError> {
        if option >= self.n_options {
            return Err(ProtocolError::UnknownOption { topic, field, option, n_options: self.n_options });
        }
        Ok(())
    }

    fn forced(&self, topic: &'static str, option: u32) -> Result<(), ProtocolError> {
        if option == crate::NOT_FORCED { Ok(()) } else { self.option(topic, "forced_option", option) }
    }

    #[allow(non_snake_case)]
    pub(crate) fn Scene(&self, m: &Scene) -> Result<(), ProtocolError> {
        const T: &str = "scene";
        self.header(Topic::Scene, &m.header)?;
        self.forced(T, m.forced_option)?;
        let n = len_le(T, "global_context_len", m.global_context_len as u64, MAX_GLOBAL_CONTEXT_DIM)?;
        finite(T, "global_context", &m.global_context[..n])?;
        let p = len_le(T, "n_points", m.n_points as u64, MAX_CLOUD_POINTS)?;
        finite32(T, "cloud", &m.cloud[..p])
    }

    #[allow(non_snake_case)]
    pub(crate) fn Candidates(&self, m: &Candidates) -> Result<(), ProtocolError> {
        const T: &str = "candidates";
        self.header(Topic::Candidates, &m.header)?;
        self.forced(T, m.forced_option)?;
        let n = len_le(T, "n", m.n as u64, MAX_CANDIDATES)?;
        if n == 0 {
            return Err(ProtocolError::LengthOutOfRange { topic: T, field: "n", len: 0, max: MAX_CANDIDATES as u64 });
        }
        for c in &m.items[..n] {
            self.option(T, "items.option", c.option)?;
            let l = len_eq(T, "items.context_len", c.context_len, self.context_len)?;
            finite(T, "items.context", &c.context[..l])?;
            finite(T, "items.d_icp", &[c.d_icp])?;
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn Action(&self, m: &Action) -> Result<(), ProtocolError> {
        const T: &str = "action";
        self.header(Topic::Action, &m.header)?;
        self.option(T, "option", m.option)?;
        let c = len_eq(T, "context_len", m.context_len, self.context_len)?;
        let w = len_eq(T, "omega_len", m.omega_len, self.omega_len)?;
        len_le(T, "candidate", m.candidate as u64, MAX_CANDIDATES - 1)?;
        finite(T, "context", &m.context[..c])?;
        finite(T, "omega", &m.omega[..w])?;
        finite(T, "predicted_mean", &[m.predicted_mean])?;
        finite(T, "predicted_std", &[m.predicted_std])?;
        // The score may be −∞ only if every candidate was; that is still a valid choice.
        if m.score.is_nan() {
            return Err(ProtocolError::NonFinite { topic: T, field: "score", index: 0, value: m.score });
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn Outcome(&self, m: &Outcome) -> Result<(), ProtocolError> {
        const T: &str = "outcome";
        self.header(Topic::Outcome, &m.header)?;
        self.option(T, "option", m.option)?;
        let c = len_eq(T, "context_len", m.context_len, self.context_len)?;
        let w = len_eq(T, "omega_len", m.omega_len, self.omega_len)?;
        let o = len_eq(T, "outcome_len", m.outcome_len, self.outcome_len)?;
        finite(T, "context", &m.context[..c])?;
        finite(T, "omega", &m.omega[..w])?;
        finite(T, "outcome", &m.outcome[..o])?;
        if m.lifted > 1 {
            return Err(ProtocolError::InvalidValue { topic: T, field: "lifted", value: m.lifted as f64 });
        }
        let n = len_le(T, "n_contacts", m.n_contacts as u64, MAX_CONTACTS)?;
        finite32(T, "contacts", &m.contacts[..n])?;
        finite(T, "measured_omega", &m.measured_omega[..w])?;
        let cf = len_le(T, "context_free_len", m.context_free_len as u64, MAX_CONTEXT_FREE_DIM)?;
        finite(T, "context_free", &m.context_free[..cf])?;
        if m.header.episode >= MAX_OUTCOMES as u64 {
            return Err(ProtocolError::LengthOutOfRange { topic: T, field: "header.episode", len: m.header.episode, max: MAX_OUTCOMES as u64 - 1 });
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn GroundTruth(&self, m: &GroundTruth) -> Result<(), ProtocolError> {
        const T: &str = "ground_truth";
        self.header(Topic::GroundTruth, &m.header)?;
        self.option(T, "option", m.option)?;
        let w = len_eq(T, "omega_len", m.omega_len, self.omega_len)?;
        finite(T, "true_reward", &[m.true_reward])?;
        finite(T, "executed_omega", &m.executed_omega[..w])?;
        finite(T, "detail", &m.detail)?;
        finite(T, "view", &m.view)
    }

    #[allow(non_snake_case)]
    pub(crate) fn Query(&self, m: &Query) -> Result<(), ProtocolError> {
        const T: &str = "query";
        self.header(Topic::Query, &m.header)?;
        len_le(T, "first", m.first, MAX_OUTCOMES - 1)?;
        len_le(T, "second", m.second, MAX_OUTCOMES - 1)?;
        let o = len_eq(T, "outcome_len", m.outcome_len, self.outcome_len)?;
        finite(T, "first_outcome", &m.first_outcome[..o])?;
        finite(T, "second_outcome", &m.second_outcome[..o])?;
        finite(T, "expected_information_gain", &[m.expected_information_gain])
    }

    #[allow(non_snake_case)]
    pub(crate) fn Preference(&self, m: &Preference) -> Result<(), ProtocolError> {
        const T: &str = "preference";
        self.header(Topic::Preference, &m.header)?;
        if m.skipped > 1 {
            return Err(ProtocolError::InvalidValue { topic: T, field: "skipped", value: m.skipped as f64 });
        }
        if m.skipped == 0 {
            len_le(T, "winner", m.winner, MAX_OUTCOMES - 1)?;
            len_le(T, "loser", m.loser, MAX_OUTCOMES - 1)?;
            if m.winner == m.loser {
                return Err(ProtocolError::InvalidValue { topic: T, field: "loser", value: m.loser as f64 });
            }
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn RewardTable(&self, m: &RewardTable) -> Result<(), ProtocolError> {
        const T: &str = "reward_table";
        self.header(Topic::RewardTable, &m.header)?;
        let n = len_le(T, "n", m.n as u64, MAX_OUTCOMES)?;
        finite(T, "mean", &m.mean[..n])?;
        finite(T, "variance", &m.variance[..n])?;
        if let Some(&v) = m.variance[..n].iter().find(|v| **v < 0.0) {
            return Err(ProtocolError::InvalidValue { topic: T, field: "variance", value: v });
        }
        let d = len_le(T, "outcome_len", m.outcome_len as u64, MAX_OUTCOME_DIM)?;
        let ns = len_le(T, "n_support", m.n_support as u64, MAX_OUTCOMES)?;
        if d > 0 {
            finite(T, "weights", &m.weights[..ns])?;
            for x in &m.support[..ns] {
                finite(T, "support", &x[..d])?;
            }
            positive(T, "kernel_sigma_f", &[m.kernel_sigma_f])?;
            positive(T, "kernel_lengthscales", &m.kernel_lengthscales[..d])?;
            finite(T, "linear_slopes", &m.linear_slopes[..d])?;
            finite(T, "linear_slope_cov", &m.linear_slope_cov)?;
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn Dataset(&self, m: &Dataset) -> Result<(), ProtocolError> {
        const T: &str = "dataset";
        self.header(Topic::Dataset, &m.header)?;
        let c = len_eq(T, "context_len", m.context_len, self.context_len)?;
        let w = len_eq(T, "omega_len", m.omega_len, self.omega_len)?;
        let n = len_le(T, "n", m.n as u64, MAX_DATASET_ROWS)?;
        for r in &m.rows[..n] {
            self.option(T, "rows.option", r.option)?;
            if r.kind().is_none() {
                return Err(ProtocolError::InvalidValue { topic: T, field: "rows.kind", value: r.kind as f64 });
            }
            finite(T, "rows.context", &r.context[..c])?;
            finite(T, "rows.omega", &r.omega[..w])?;
            finite(T, "rows.reward", &[r.reward])?;
        }
        let g = &m.surrogate;
        if g.kind > 2 {
            return Err(ProtocolError::InvalidValue { topic: T, field: "surrogate.kind", value: g.kind as f64 });
        }
        let d = len_le(T, "surrogate.outcome_len", g.outcome_len as u64, MAX_OUTCOME_DIM)?;
        let ns = len_le(T, "surrogate.n_support", g.n_support as u64, MAX_OUTCOMES)?;
        if g.kind == 1 {
            positive(T, "surrogate.sigma_f", &[g.sigma_f])?;
            positive(T, "surrogate.lengthscales", &g.lengthscales[..d])?;
            finite(T, "surrogate.offset", &[g.offset])?;
            for x in &g.support[..ns] {
                finite(T, "surrogate.support", &x[..d])?;
            }
            finite(T, "surrogate.weights", &g.weights[..ns])?;
            finite(T, "surrogate.linear_slopes", &g.linear_slopes[..d])?;
            finite(T, "surrogate.linear_slope_cov", &g.linear_slope_cov)?;
        }
        for f in &g.forward {
            let nf = len_le(T, "surrogate.forward.n_features", f.n_features as u64, MAX_FORWARD_FEATURES)?;
            let no = len_le(T, "surrogate.forward.output_len", f.output_len as u64, MAX_CONTEXT_FREE_DIM)?;
            for c in &f.coefficients[..nf] {
                finite(T, "surrogate.forward.coefficients", &c[..no])?;
            }
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn PolicySet(&self, m: &PolicySet) -> Result<(), ProtocolError> {
        const T: &str = "policy_set";
        self.header(Topic::PolicySet, &m.header)?;
        len_eq(T, "n_options", m.n_options, self.n_options)?;
        finite(T, "last_kl", &m.last_kl[..m.n_options as usize])?;
        for p in &m.options[..m.n_options as usize] {
            let f = len_le(T, "options.n_features", p.n_features as u64, MAX_FEATURES)?;
            if f == 0 {
                return Err(ProtocolError::LengthOutOfRange { topic: T, field: "options.n_features", len: 0, max: MAX_FEATURES as u64 });
            }
            let c = len_eq(T, "options.context_len", p.context_len, self.context_len)?;
            let w = len_eq(T, "options.omega_len", p.omega_len, self.omega_len)?;
            for row in &p.centers[..f] {
                finite(T, "options.centers", &row[..c])?;
            }
            finite(T, "options.bandwidth", &p.bandwidth[..c])?;
            if p.bandwidth[..c].iter().any(|&b| b <= 0.0) {
                return Err(ProtocolError::InvalidValue { topic: T, field: "options.bandwidth", value: p.bandwidth[..c].iter().cloned().fold(f64::INFINITY, f64::min) });
            }
            for row in &p.weights[..f] {
                finite(T, "options.weights", &row[..w])?;
            }
            for (i, row) in p.covariance[..w].iter().enumerate() {
                finite(T, "options.covariance", &row[..w])?;
                if row[i] <= 0.0 {
                    return Err(ProtocolError::InvalidValue { topic: T, field: "options.covariance", value: row[i] });
                }
            }
        }
        Ok(())
    }

    #[allow(non_snake_case)]
    pub(crate) fn Heartbeat(&self, m: &Heartbeat) -> Result<(), ProtocolError> {
        self.header(Topic::Heartbeat, &m.header)
    }

    #[allow(non_snake_case)]
    pub(crate) fn RunControl(&self, m: &RunControl) -> Result<(), ProtocolError> {
        self.header(Topic::RunControl, &m.header)?;
        if m.command > Command::Stop as u32 {
            return Err(ProtocolError::InvalidValue { topic: "run_control", field: "command", value: m.command as f64 });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v() -> Validator {
        Validator { run_id: 9, n_options: 2, context_len: 1, omega_len: 6, outcome_len: 2 }
    }

    fn good_outcome() -> Box<Outcome> {
        let mut m = Outcome::boxed_zeroed();
        m.header.run_id = 9;
        m.header.topic = Topic::Outcome as u32;
        m.header.sender = ProcessId::Physics as u32;
        m.context_len = 1;
        m.omega_len = 6;
        m.outcome_len = 2;
        m
    }

    #[test]
    fn accepts_a_good_outcome() {
        assert_eq!(good_outcome().validate(&v()), Ok(()));
    }

    #[test]
    fn rejects_nan_unknown_option_bad_lengths_and_foreign_runs() {
        let mut m = good_outcome();
        m.outcome[1] = f64::NAN;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::NonFinite { field: "outcome", index: 1, .. })));

        let mut m = good_outcome();
        m.option = 2;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::UnknownOption { option: 2, .. })));

        let mut m = good_outcome();
        m.n_contacts = MAX_CONTACTS as u32 + 1;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::LengthOutOfRange { field: "n_contacts", .. })));

        let mut m = good_outcome();
        m.omega_len = 5;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::LengthOutOfRange { field: "omega_len", .. })));

        let mut m = good_outcome();
        m.header.run_id = 10;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::WrongRun { .. })));

        let mut m = good_outcome();
        m.header.topic = Topic::Action as u32;
        assert!(matches!(m.validate(&v()), Err(ProtocolError::WrongTopic { .. })));
    }

    #[test]
    fn rejects_a_self_preference() {
        let mut p = Preference::boxed_zeroed();
        p.header.run_id = 9;
        p.header.topic = Topic::Preference as u32;
        p.winner = 3;
        p.loser = 3;
        assert!(p.validate(&v()).is_err());
        p.loser = 2;
        assert_eq!(p.validate(&v()), Ok(()));
    }
}
