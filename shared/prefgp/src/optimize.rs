//! A small bounded L-BFGS (projected two-loop recursion with an Armijo search along the
//! projected path), private to this crate until `prefhrl_gp::optimize::minimize` is available.
//! It is meant for a handful of variables (log hyper-parameters).

/// Options of [`minimize`].
#[derive(Clone, Debug)]
pub(crate) struct LbfgsOptions {
    pub max_iterations: usize,
    pub memory: usize,
    /// Stop when the projected gradient's largest component is below this.
    pub gradient_tolerance: f64,
    /// Stop when an iteration decreases `f` by less than `ftol·max(1, |f|)`.
    pub function_tolerance: f64,
    /// Largest step (infinity norm) of one iteration.
    pub max_step: f64,
}

impl Default for LbfgsOptions {
    fn default() -> Self {
        Self { max_iterations: 60, memory: 6, gradient_tolerance: 1e-5, function_tolerance: 1e-9, max_step: 2.0 }
    }
}

/// Result of [`minimize`].
#[derive(Clone, Debug)]
pub(crate) struct LbfgsResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub evaluations: usize,
}

fn project(x: &mut [f64], lo: &[f64], hi: &[f64]) {
    for i in 0..x.len() {
        x[i] = x[i].clamp(lo[i], hi[i]);
    }
}

/// Minimises `f` (which writes its gradient into the second argument and may return `+∞` for
/// an infeasible point) over the box `[lower, upper]`.
pub(crate) fn minimize(
    mut f: impl FnMut(&[f64], &mut [f64]) -> f64,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    opts: &LbfgsOptions,
) -> LbfgsResult {
    let n = x0.len();
    let mut x = x0.to_vec();
    project(&mut x, lower, upper);
    let mut g = vec![0.0; n];
    let mut fx = f(&x, &mut g);
    let mut evaluations = 1;
    if !fx.is_finite() {
        return LbfgsResult { x, f: fx, evaluations };
    }
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut d = vec![0.0; n];
    let mut xt = vec![0.0; n];
    let mut gt = vec![0.0; n];
    let mut alpha_buf = vec![0.0; opts.memory];
    for _ in 0..opts.max_iterations {
        // Free variables: not at a bound with the gradient pushing outwards.
        let free: Vec<bool> = (0..n)
            .map(|i| !((x[i] <= lower[i] && g[i] > 0.0) || (x[i] >= upper[i] && g[i] < 0.0)))
            .collect();
        let pg = (0..n).filter(|&i| free[i]).map(|i| g[i].abs()).fold(0.0, f64::max);
        if pg < opts.gradient_tolerance {
            break;
        }
        // Two-loop recursion restricted to the free variables.
        for i in 0..n {
            d[i] = if free[i] { -g[i] } else { 0.0 };
        }
        let h = s_hist.len();
        for j in (0..h).rev() {
            let sy: f64 = (0..n).filter(|&i| free[i]).map(|i| s_hist[j][i] * y_hist[j][i]).sum();
            if sy <= 1e-16 {
                alpha_buf[j] = 0.0;
                continue;
            }
            let a = (0..n).filter(|&i| free[i]).map(|i| s_hist[j][i] * d[i]).sum::<f64>() / sy;
            alpha_buf[j] = a;
            for i in 0..n {
                if free[i] {
                    d[i] -= a * y_hist[j][i];
                }
            }
        }
        if let (Some(s), Some(y)) = (s_hist.last(), y_hist.last()) {
            let sy: f64 = (0..n).filter(|&i| free[i]).map(|i| s[i] * y[i]).sum();
            let yy: f64 = (0..n).filter(|&i| free[i]).map(|i| y[i] * y[i]).sum();
            if sy > 1e-16 && yy > 0.0 {
                let gamma = sy / yy;
                d.iter_mut().for_each(|v| *v *= gamma);
            }
        } else {
            // First step: unit step along the normalised steepest descent.
            let gn = d.iter().map(|v| v.abs()).fold(0.0, f64::max);
            if gn > 0.0 {
                d.iter_mut().for_each(|v| *v /= gn);
            }
        }
        for j in 0..h {
            let sy: f64 = (0..n).filter(|&i| free[i]).map(|i| s_hist[j][i] * y_hist[j][i]).sum();
            if sy <= 1e-16 {
                continue;
            }
            let b = (0..n).filter(|&i| free[i]).map(|i| y_hist[j][i] * d[i]).sum::<f64>() / sy;
            for i in 0..n {
                if free[i] {
                    d[i] += s_hist[j][i] * (alpha_buf[j] - b);
                }
            }
        }
        let mut slope: f64 = (0..n).map(|i| g[i] * d[i]).sum();
        if !(slope < 0.0) {
            s_hist.clear();
            y_hist.clear();
            let gn = (0..n).filter(|&i| free[i]).map(|i| g[i].abs()).fold(0.0, f64::max);
            for i in 0..n {
                d[i] = if free[i] { -g[i] / gn } else { 0.0 };
            }
            slope = (0..n).map(|i| g[i] * d[i]).sum();
        }
        let dn = d.iter().map(|v| v.abs()).fold(0.0, f64::max);
        if dn > opts.max_step {
            d.iter_mut().for_each(|v| *v *= opts.max_step / dn);
            slope *= opts.max_step / dn;
        }
        let _ = slope;
        // Armijo backtracking along the projected path.
        let mut t = 1.0;
        let mut ft = f64::INFINITY;
        let mut ok = false;
        for _ in 0..30 {
            for i in 0..n {
                xt[i] = x[i] + t * d[i];
            }
            project(&mut xt, lower, upper);
            ft = f(&xt, &mut gt);
            evaluations += 1;
            let decrease: f64 = (0..n).map(|i| g[i] * (xt[i] - x[i])).sum();
            if ft.is_finite() && ft <= fx + 1e-4 * decrease {
                ok = true;
                break;
            }
            t *= 0.5;
        }
        if !ok {
            break;
        }
        let s: Vec<f64> = (0..n).map(|i| xt[i] - x[i]).collect();
        let y: Vec<f64> = (0..n).map(|i| gt[i] - g[i]).collect();
        let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
        if sy > 1e-12 {
            if s_hist.len() == opts.memory {
                s_hist.remove(0);
                y_hist.remove(0);
            }
            s_hist.push(s);
            y_hist.push(y);
        }
        let small = fx - ft <= opts.function_tolerance * fx.abs().max(1.0);
        x.copy_from_slice(&xt);
        g.copy_from_slice(&gt);
        fx = ft;
        if small {
            break;
        }
    }
    LbfgsResult { x, f: fx, evaluations }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rosenbrock_with_bounds() {
        let f = |x: &[f64], g: &mut [f64]| {
            let (a, b) = (x[0], x[1]);
            g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
            g[1] = 200.0 * (b - a * a);
            (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
        };
        let o = LbfgsOptions { max_iterations: 500, function_tolerance: 0.0, gradient_tolerance: 1e-9, ..Default::default() };
        let r = minimize(f, &[-1.2, 1.0], &[-2.0, -2.0], &[2.0, 2.0], &o);
        assert!((r.x[0] - 1.0).abs() < 1e-5 && (r.x[1] - 1.0).abs() < 1e-5, "{:?}", r);
        // Active bound: minimum of the same function on x ≤ 0.5.
        let r = minimize(f, &[-1.2, 1.0], &[-2.0, -2.0], &[0.5, 2.0], &o);
        assert!((r.x[0] - 0.5).abs() < 1e-9 && (r.x[1] - 0.25).abs() < 1e-4, "{:?}", r);
    }
}
