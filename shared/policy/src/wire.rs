//! The policy wire format: a lower-level policy π_l^k(ω|s) = N(ψ(s)ᵀw, Σ_ω)
//! ([`LinearGaussianPolicy`]) copied into the fixed-capacity [`PolicyParams`] of a
//! [`prefhrl_protocol::PolicySet`] message and back.
//!
//! The message's capacities and the REPS crate's must agree, or a policy the learner holds
//! would not fit its message: the `const` assertions below fail the build if they do not.

use prefhrl_protocol::{PolicyParams, MAX_CONTEXT_DIM, MAX_FEATURES, MAX_OMEGA_DIM};
use prefhrl_reps::{ContextFeatures, LinearGaussianPolicy};

// The capacities of the message and of the policies it carries are one set of numbers.
const _: () = assert!(MAX_FEATURES == prefhrl_reps::MAX_FEATURES, "protocol and reps disagree on MAX_FEATURES");
const _: () = assert!(MAX_OMEGA_DIM >= prefhrl_reps::MAX_OMEGA_DIM, "a policy's ω does not fit PolicyParams");
const _: () = assert!(MAX_CONTEXT_DIM >= prefhrl_reps::MAX_CONTEXT_DIM, "a policy's context does not fit PolicyParams");

/// Writes `p` into `slot` (which the outbox has zeroed).
pub fn encode(p: &LinearGaussianPolicy, slot: &mut PolicyParams) {
    let f = p.features();
    let (c, d, nf) = (p.context_dim(), p.omega_dim(), p.n_features());
    slot.n_features = nf as u32;
    slot.context_len = c as u32;
    slot.omega_len = d as u32;
    // Feature 0 is the bias; centre m (1-based feature index) is centres row m−1.
    for m in 0..f.n_centres() {
        slot.centers[m + 1][..c].copy_from_slice(&f.centres()[m * c..(m + 1) * c]);
    }
    slot.bandwidth[..c].copy_from_slice(f.bandwidth());
    for j in 0..nf {
        slot.weights[j][..d].copy_from_slice(&p.weights()[j * d..(j + 1) * d]);
    }
    for i in 0..d {
        slot.covariance[i][..d].copy_from_slice(&p.covariance()[i * d..(i + 1) * d]);
    }
}

/// Rebuilds a policy from a validated [`PolicyParams`].
pub fn decode(slot: &PolicyParams) -> Result<LinearGaussianPolicy, prefhrl_reps::RepsError> {
    let (c, d, nf) = (slot.context_len as usize, slot.omega_len as usize, slot.n_features as usize);
    let (c, d, nf) = (c.min(MAX_CONTEXT_DIM), d.min(MAX_OMEGA_DIM), nf.clamp(1, MAX_FEATURES));
    let mut centres = Vec::with_capacity((nf - 1) * c);
    for m in 1..nf {
        centres.extend_from_slice(&slot.centers[m][..c]);
    }
    let features = ContextFeatures::new(c, centres, slot.bandwidth[..c].to_vec())?;
    let mut w = Vec::with_capacity(nf * d);
    for j in 0..nf {
        w.extend_from_slice(&slot.weights[j][..d]);
    }
    let mut cov = Vec::with_capacity(d * d);
    for i in 0..d {
        cov.extend_from_slice(&slot.covariance[i][..d]);
    }
    LinearGaussianPolicy::from_parts(features, w, cov)
}
