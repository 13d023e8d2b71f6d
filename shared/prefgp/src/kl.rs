//! The paper's active-learning criterion (Sec. III-A.2):
//!
//! `EIG(r, s) = p(r≻s|D) · KL[p(R_o|D⁺) ‖ p(R_o|D)] + p(s≻r|D) · KL[p(R_o|D⁻) ‖ p(R_o|D)]`,
//!
//! `D^± = D ∪ {r≻s}` / `D ∪ {s≻r}`, every posterior being the Laplace Gaussian over the latent
//! rewards of **all** `N` outcomes.  Each hypothetical posterior is refitted by warm-started
//! Newton steps from `[α; 0]` (hyper-parameters held).
//!
//! **KL in comparison space.** Let `N = N(µ, Σ)` (data `D`, `M` preferences) and
//! `N⁺ = N(µ⁺, Σ⁺)` (`M + 1`), `Σ⁻¹ = K⁻¹ + AᵀΛA`.  In whitened coordinates `r = L_K u`
//! (`K = L_K L_Kᵀ`) the precisions are `P = I + L_KᵀΓL_K` and `P⁺`, and
//! `KL = ½[tr(P P⁺⁻¹) + (µ_u − µ_u⁺)ᵀP(µ_u − µ_u⁺) − N + ln|P⁺| − ln|P|]`.
//! Every term reduces exactly to `(M+1)`-dimensional quantities, so `K` is never factorised
//! (it may be singular, e.g. duplicate outcomes):
//!
//! * `ln|P| = ln|B|` (Sylvester), so `ln|P⁺| − ln|P| = ln|B⁺| − ln|B|`;
//! * `tr(P P⁺⁻¹) − N = Σ_{k<M} [λ_k S⁺_kk − (1 − (B⁺⁻¹)_kk)] − (1 − (B⁺⁻¹)_MM)`, with
//!   `S⁺ = diag(A Σ⁺ Aᵀ) = (1 − diag B⁺⁻¹)/λ⁺` (posterior variances of the differences);
//! * with `d = [α; 0] − α⁺` (so `µ − µ⁺ = K A⁺ᵀ d`) and `w = C⁺ d`:
//!   `(µ − µ⁺)ᵀ Σ⁻¹ (µ − µ⁺) = dᵀw + Σ_{k<M} λ_k w_k²`.
//!
//! The unit test `matches_whitened_formula` checks this against the `N`-dimensional whitened
//! formula above.  The result is clamped at 0 against rounding (it is ≥ 0 mathematically).

use crate::laplace::newton;
use crate::linalg::{Scratch, inverse_b_diag};
use crate::model::PreferenceGp;
use crate::PrefGpError;

impl PreferenceGp {
    /// `KL[p(R_o | D ∪ {winner ≻ loser}) ‖ p(R_o | D)]` for two stored outcomes.
    pub fn information_gain(&self, winner: usize, loser: usize) -> Result<f64, PrefGpError> {
        self.require_current()?;
        self.check_index(winner)?;
        self.check_index(loser)?;
        if winner == loser {
            return Err(PrefGpError::SelfPair { index: winner });
        }
        self.kl_hypothetical(winner, loser, &mut Scratch::default())
    }

    /// The paper's expected information gain of querying the pair `(r, s)` of stored outcomes:
    /// `p(r≻s) KL[D⁺‖D] + p(s≻r) KL[D⁻‖D]` (≥ 0).  Needs a current fit ([`Self::fit`]).
    pub fn expected_information_gain(&self, r: usize, s: usize) -> Result<f64, PrefGpError> {
        self.require_current()?;
        self.check_index(r)?;
        self.check_index(s)?;
        if r == s {
            return Err(PrefGpError::SelfPair { index: r });
        }
        let p = self.preference_probability_indices(r, s)?;
        let mut scratch = Scratch::default();
        let kl_plus = self.kl_hypothetical(r, s, &mut scratch)?;
        let kl_minus = self.kl_hypothetical(s, r, &mut scratch)?;
        Ok(p * kl_plus + (1.0 - p) * kl_minus)
    }

    fn kl_hypothetical(&self, w: usize, l: usize, scratch: &mut Scratch) -> Result<f64, PrefGpError> {
        let m = self.state.m;
        let m1 = m + 1;
        let n = self.num_outcomes();
        let dim = self.dim;
        let pt = |i: usize| &self.x[i * dim..(i + 1) * dim];
        // C⁺ = [[C, c], [cᵀ, c_new]].
        let mut c1 = vec![0.0; m1 * m1];
        for j in 0..m {
            c1[j * m1..j * m1 + m].copy_from_slice(&self.state.c[j * m..(j + 1) * m]);
        }
        let (xw, xl) = (pt(w), pt(l));
        for (k, &(v, u)) in self.pairs[..m].iter().enumerate() {
            let (xv, xu) = (pt(v), pt(u));
            let ck = self.kernel.eval(xv, xw) - self.kernel.eval(xv, xl) - self.kernel.eval(xu, xw)
                + self.kernel.eval(xu, xl);
            c1[m * m1 + k] = ck;
            c1[k * m1 + m] = ck;
        }
        c1[m * m1 + m] = self.kernel.diag(xw) + self.kernel.diag(xl) - 2.0 * self.kernel.eval(xw, xl);
        let mut pairs1 = Vec::with_capacity(m1);
        pairs1.extend_from_slice(&self.pairs[..m]);
        pairs1.push((w, l));
        let lap = &self.state.lap;
        let mut warm = lap.alpha.clone();
        warm.push(0.0);
        let lp = newton(&c1, &pairs1, n, self.noise_scale(), &warm, &self.newton_options, scratch)?;
        // diag(B⁺⁻¹).
        let mut linv = Vec::new();
        let mut bd = Vec::new();
        inverse_b_diag(&lp.chol, m1, &mut linv, &mut bd);
        let mut trace = -(1.0 - bd[m]);
        for k in 0..m {
            let ckk = c1[k * m1 + k].max(0.0);
            let one_minus = 1.0 - bd[k];
            // S⁺_kk = (1 − (B⁺⁻¹)_kk)/λ⁺_k, clamped to the prior variance; where λ⁺_k is tiny so
            // is λ_k (the MAPs are close), which bounds the effect of rounding in (B⁺⁻¹)_kk.
            let s_kk = if lp.lambda[k] > 0.0 { (one_minus / lp.lambda[k]).clamp(0.0, ckk) } else { ckk };
            trace += lap.lambda[k] * s_kk - one_minus;
        }
        // Mahalanobis term.
        let mut d = vec![0.0; m1];
        for k in 0..m {
            d[k] = lap.alpha[k] - lp.alpha[k];
        }
        d[m] = -lp.alpha[m];
        let mut wv = vec![0.0; m1];
        crate::linalg::symv(&c1, m1, &d, &mut wv);
        let mut maha: f64 = d.iter().zip(&wv).map(|(a, b)| a * b).sum();
        for k in 0..m {
            maha += lap.lambda[k] * wv[k] * wv[k];
        }
        let kl = 0.5 * (trace + maha + lp.log_det_b - lap.log_det_b);
        if !kl.is_finite() {
            return Err(PrefGpError::NonFinite("KL divergence"));
        }
        Ok(kl.max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use crate::{PreferenceGp, PreferenceHyper};
    use faer::{Mat, Side};
    use faer::linalg::solvers::DenseSolveCore;

    fn whitened_kl(gp: &PreferenceGp, w: usize, l: usize) -> f64 {
        // Brute-force N-dimensional reference: refit a copy with the extra preference.
        let mut gp1 = gp.clone();
        gp1.add_preference(w, l).unwrap();
        gp1.fit().unwrap();
        let n = gp.num_outcomes();
        let dim = gp.dim;
        let k = Mat::<f64>::from_fn(n, n, |i, j| {
            gp.kernel.eval(&gp.x[i * dim..(i + 1) * dim], &gp.x[j * dim..(j + 1) * dim])
        });
        let lk = k.llt(Side::Lower).unwrap();
        let lk = lk.L().to_owned();
        let prec = |g: &PreferenceGp| -> (Mat<f64>, Mat<f64>) {
            let m = g.state.m;
            let mut gam = Mat::<f64>::zeros(n, n);
            let mut a = Mat::<f64>::zeros(n, 1);
            for (kk, &(v, u)) in g.pairs[..m].iter().enumerate() {
                let lam = g.state.lap.lambda[kk];
                for (i, si) in [(v, 1.0), (u, -1.0)] {
                    for (j, sj) in [(v, 1.0), (u, -1.0)] {
                        gam[(i, j)] += lam * si * sj;
                    }
                }
                a[(v, 0)] += g.state.lap.alpha[kk];
                a[(u, 0)] -= g.state.lap.alpha[kk];
            }
            let p = Mat::<f64>::identity(n, n) + lk.transpose() * &gam * &lk;
            let mu_u = lk.transpose() * &a;
            (p, mu_u)
        };
        let (p, mu) = prec(gp);
        let (p1, mu1) = prec(&gp1);
        let p1_llt = p1.llt(Side::Lower).unwrap();
        let p1_inv = p1_llt.inverse();
        let tr = (&p * &p1_inv).diagonal().column_vector().iter().sum::<f64>();
        let dmu = &mu - &mu1;
        let maha = (dmu.transpose() * &p * &dmu)[(0, 0)];
        let ld = |m: &Mat<f64>| {
            let l = m.llt(Side::Lower).unwrap();
            (0..n).map(|i| l.L()[(i, i)].ln()).sum::<f64>() * 2.0
        };
        0.5 * (tr + maha - n as f64 + ld(&p1) - ld(&p))
    }

    #[test]
    fn matches_whitened_formula() {
        let mut gp = PreferenceGp::new(2, PreferenceHyper::isotropic(2, 1.5, 1.0, 0.6)).unwrap();
        let pts = [[0.0, 0.0], [1.0, 0.2], [0.3, 0.9], [0.8, 0.8], [0.5, 0.4], [0.1, 0.6], [0.9, 0.1]];
        for p in &pts {
            gp.add_outcome(p).unwrap();
        }
        for &(w, l) in &[(1, 0), (3, 2), (3, 0), (4, 5), (1, 4), (0, 6)] {
            gp.add_preference(w, l).unwrap();
        }
        gp.fit().unwrap();
        for &(w, l) in &[(2, 6), (6, 2), (1, 0), (5, 3)] {
            let fast = gp.information_gain(w, l).unwrap();
            let slow = whitened_kl(&gp, w, l);
            assert!((fast - slow).abs() < 1e-8 * (1.0 + slow), "({w},{l}): {fast} vs {slow}");
            assert!(fast > 0.0);
        }
    }
}
