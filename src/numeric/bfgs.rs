//! BFGS with a weak Wolfe line search for nonsmooth minimisation, as Lewis
//! and Overton ("Nonsmooth optimization via quasi-Newton methods", Math.
//! Program. 141, 2013) use it and HIFOO runs it over fixed-structure gains:
//! on a max of smooth functions (a worst case over sampled plants, a
//! spectral abscissa) BFGS with an inexact line search that only asks for a
//! sufficient decrease and a weak curvature condition converges to a local
//! minimiser in practice, where a strong Wolfe search would stall at the
//! kinks. HIFOO's gradient-sampling phase is not written: the caller's
//! restarts from several points take its place.
//!
//! The objective returns (f, ∇f); f = +∞ (outside the region where it is
//! defined, e.g. an unstable closed loop) makes the line search shrink the
//! step. Tested in tests/design_robust.rs (a quadratic, a max of smooth
//! functions, a region where f is +∞).

/// Limits of one minimisation.
#[derive(Clone, Copy, Debug)]
pub struct BfgsOptions {
    pub max_iterations: usize,
    /// Stop when ‖∇f‖ ≤ this.
    pub gradient_tol: f64,
    /// Stop when f decreased by less than this × |f| over 5 iterations.
    pub decrease_tol: f64,
}

impl Default for BfgsOptions {
    fn default() -> Self {
        BfgsOptions {
            max_iterations: 200,
            gradient_tol: 1e-10,
            decrease_tol: 1e-12,
        }
    }
}

/// The end of a minimisation.
#[derive(Clone, Debug)]
pub struct BfgsResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub iterations: usize,
    pub evaluations: usize,
    /// Why it stopped.
    pub stop: &'static str,
}

/// The objective: x ↦ (f(x), ∇f(x)).
pub type Objective<'a> = dyn FnMut(&[f64]) -> (f64, Vec<f64>) + 'a;

const C1: f64 = 1e-4;
const C2: f64 = 0.9;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// x + t d.
fn step(x: &[f64], t: f64, d: &[f64]) -> Vec<f64> {
    x.iter().zip(d).map(|(a, b)| a + t * b).collect()
}

/// The weak Wolfe line search along d from (x, f, g) (Lewis–Overton's
/// bracketing: double until the sufficient decrease fails, then bisect):
/// (t, x + t d, f, g), or None when no step decreases f.
fn weak_wolfe(
    obj: &mut Objective,
    x: &[f64],
    f: f64,
    g: &[f64],
    d: &[f64],
    evaluations: &mut usize,
) -> Option<(Vec<f64>, f64, Vec<f64>)> {
    let gd = dot(g, d);
    let (mut lo, mut hi, mut t) = (0.0, f64::INFINITY, 1.0);
    let mut best: Option<(Vec<f64>, f64, Vec<f64>)> = None;
    for _ in 0..60 {
        let x1 = step(x, t, d);
        let (f1, g1) = obj(&x1);
        *evaluations += 1;
        if !(f1 <= f + C1 * t * gd) {
            hi = t;
        } else if dot(&g1, d) < C2 * gd {
            lo = t;
            if best.as_ref().is_none_or(|b| f1 < b.1) {
                best = Some((x1, f1, g1));
            }
        } else {
            return Some((x1, f1, g1));
        }
        t = if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            2.0 * lo.max(t)
        };
        if hi.is_finite() && hi - lo < 1e-16 * hi.max(1.0) {
            break;
        }
    }
    best.filter(|b| b.1 < f)
}

/// Minimise `obj` from `x0` (where f must be finite).
pub fn minimise(
    obj: &mut Objective,
    x0: &[f64],
    opts: &BfgsOptions,
    stop_early: &mut dyn FnMut(usize, f64) -> bool,
) -> BfgsResult {
    let n = x0.len();
    let (mut x, (mut f, mut g)) = (x0.to_vec(), obj(x0));
    let mut evaluations = 1;
    let mut h = identity(n);
    let mut history = vec![f];
    let result = |x: Vec<f64>, f, iterations, evaluations, stop| BfgsResult {
        x,
        f,
        iterations,
        evaluations,
        stop,
    };
    if !f.is_finite() {
        return result(x, f, 0, evaluations, "not finite at the start");
    }
    for it in 0..opts.max_iterations {
        if dot(&g, &g).sqrt() <= opts.gradient_tol {
            return result(x, f, it, evaluations, "gradient below tolerance");
        }
        if stop_early(it, f) {
            return result(x, f, it, evaluations, "time limit");
        }
        let mut d = mat_vec(&h, &g, -1.0);
        if dot(&d, &g) >= 0.0 {
            h = identity(n);
            d = g.iter().map(|v| -v).collect();
        }
        let Some((x1, f1, g1)) = weak_wolfe(obj, &x, f, &g, &d, &mut evaluations) else {
            return result(x, f, it, evaluations, "line search found no decrease");
        };
        let s: Vec<f64> = x1.iter().zip(&x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = g1.iter().zip(&g).map(|(a, b)| a - b).collect();
        if it == 0 && dot(&y, &y) > 0.0 && dot(&s, &y) > 0.0 {
            // Nocedal–Wright's scaling of the first inverse Hessian.
            let gamma = dot(&s, &y) / dot(&y, &y);
            h.iter_mut().flatten().for_each(|v| *v *= gamma);
        }
        update_inverse_hessian(&mut h, &s, &y);
        (x, f, g) = (x1, f1, g1);
        history.push(f);
        if history.len() > 5 {
            let old = history[history.len() - 6];
            if old - f <= opts.decrease_tol * f.abs() {
                return result(x, f, it + 1, evaluations, "no decrease over 5 iterations");
            }
        }
    }
    let iterations = opts.max_iterations;
    result(x, f, iterations, evaluations, "iteration limit")
}

fn identity(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|i| (0..n).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect()
}

/// c · H v.
fn mat_vec(h: &[Vec<f64>], v: &[f64], c: f64) -> Vec<f64> {
    h.iter().map(|row| c * dot(row, v)).collect()
}

/// H ← (I − ρ s yᵀ) H (I − ρ y sᵀ) + ρ s sᵀ, ρ = 1/(yᵀs); skipped unless yᵀs > 0.
fn update_inverse_hessian(h: &mut [Vec<f64>], s: &[f64], y: &[f64]) {
    let sy = dot(s, y);
    if !(sy > 0.0 && sy.is_finite()) {
        return;
    }
    let rho = 1.0 / sy;
    let hy = mat_vec(h, y, 1.0);
    let yhy = dot(y, &hy);
    let n = s.len();
    for i in 0..n {
        for j in 0..n {
            h[i][j] += -rho * (hy[i] * s[j] + s[i] * hy[j]) + (rho * rho * yhy + rho) * s[i] * s[j];
        }
    }
}
