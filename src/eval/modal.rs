//! Exact band integrals of a point's PSD by partial fractions, for the CPU
//! reference backend.
//!
//! GPU twin: `shaders/modal_form.wgsl`.
//!
//! This file exists because the band mean squares and the W_k-weighted mean
//! square are integrals of a rational function with known poles, which have a
//! closed form: no quadrature node is needed where the point's eigenvectors
//! are well conditioned. On the real Schur form T = Qᵀ A Q of a stable point
//! (1 × 1 and 2 × 2 diagonal blocks), with b = Qᵀ d and the output rows c_i,
//!
//! ```text
//!   y_i(s) = c_i (sI − T)⁻¹ b = Σ_k r_ik/(s − λ_k),   r_ik = (c_i v_k)(w_k b)/(w_k v_k)
//!   |y_i(jω)|² = y_i(s)·y_i(−s) at s = jω = Σ_k ρ_ik [1/(s − λ_k) − 1/(s + λ_k)],
//!                                              ρ_ik = r_ik·y_i(−λ_k)
//!   ∫_{ω1}^{ω2} |y_i(jω)|² dω = Σ_k Re[ρ_ik (−j) ΔE_k],
//!        ΔE_k = [ln(z_k + jω) − ln(z_k − jω)]_{ω1}^{ω2},  z_k = −λ_k (Re z_k > 0)
//! ```
//!
//! v_k and w_k are the right and left eigenvectors of T (back and forward
//! substitution from their diagonal block). A complex pair is carried by its
//! eigenvalue with Im λ > 0 and counted twice (the conjugate's term is the
//! conjugate). Over the whole axis ΔE_k = 2πj, so Σ_k Re ρ_ik = c_i X c_iᵀ,
//! the Lyapunov value: [`ModalForm::totals_agree`] checks that identity
//! against the independent Lyapunov solve before any band is taken from here.
//!
//! The W_k-weighted mean square is the same integral for the cascade
//! W(s)·y_i(s), whose poles are the λ_k and the weighting's: residues
//! r_ik·W(λ_k) at the first, Res(W, p)·y_i(p) at the second.
//!
//! # Accuracy and the guard
//!
//! Each ΔE_k is formed from differences that do not cancel (`log1p` of the
//! exact increments, one `atan2` of a product of unit-modulus factors). The
//! terms of the sum are accurate to about ε·κ relative, with κ the largest
//! eigenvalue condition number ‖v_k‖‖w_k‖/|w_k v_k| (near-defective T makes
//! residues large and cancelling). An integral is returned only where
//!
//! ```text
//!   GUARD_EPS · κ · Σ_k |ρ_ik ΔE_k|  ≤  TOLERANCE · |∫|,
//! ```
//!
//! i.e. where cancellation and conditioning together cannot cost more than
//! [`TOLERANCE`] relative; elsewhere the caller integrates by the quadrature
//! of `ride` (see `cpu::write_ride_metrics`).
use crate::eval::ride::WeightedRmsSpec;
use crate::family::parametric::{MAX_OUTPUTS, MAX_STATES};
use nalgebra::Complex;

type C64 = Complex<f64>;

/// Relative accuracy an exact integral must have by the guard's estimate.
pub const TOLERANCE: f64 = 1e-9;

/// The unit of the guard's error estimate: a generous multiple of the f64
/// rounding unit (ε = 2.2e-16) for the O(n) operations that form each term.
pub const GUARD_EPS: f64 = 1e-13;

/// Most steps of [`ModalForm::refine_max`] (bisection alone would shrink
/// the bracket by 2⁻⁶⁰).
pub const MAX_NEWTON: u32 = 60;

/// Most weighting poles (four biquads).
const MAX_WEIGHTING_POLES: usize = 8;

/// Most poles of a cascade (the point's and the weighting's).
const MAX_POLES: usize = MAX_STATES + MAX_WEIGHTING_POLES;

/// One pole of a partial-fraction expansion: λ, and whether its conjugate is
/// a pole too (with the conjugate residue).
#[derive(Clone, Copy, Debug, Default)]
pub struct Pole {
    pub lambda: C64,
    pub pair: bool,
}

impl Pole {
    /// How many times its term counts (2 for a pair's representative).
    fn weight(&self) -> f64 {
        if self.pair {
            2.0
        } else {
            1.0
        }
    }
}

/// A point's outputs in partial fractions: poles, residues r_ik, the
/// products ρ_ik = r_ik·y_i(−λ_k), and the eigenvector conditioning.
#[derive(Clone, Debug)]
pub struct ModalForm {
    n_poles: usize,
    m: usize,
    poles: [Pole; MAX_STATES],
    residues: [[C64; MAX_STATES]; MAX_OUTPUTS],
    rho: [[C64; MAX_STATES]; MAX_OUTPUTS],
    /// Largest eigenvalue condition number ‖v‖‖w‖/|w v|.
    kappa: f64,
}

/// (sI − T[..n, ..n]) y = rhs for quasi-triangular T, bottom up (2 × 2
/// blocks by elimination with partial pivoting). A pivot smaller than `smin`
/// is replaced by `smin`, as LAPACK's `dtrevc` does, so that an eigenvalue
/// close to another still gives a finite vector (whose conditioning the
/// guard then sees); `smin = 0` keeps every pivot.
pub fn solve_upper<const S: usize>(
    t: &[[f64; S]; S],
    s: C64,
    n: usize,
    y: &mut [C64; S],
    smin: f64,
) {
    let pivot = |p: C64| floor_pivot(p, smin);
    let mut k = n;
    while k > 0 {
        let lo = k - 1;
        let res = |r: usize, y: &[C64; S]| {
            let mut acc = y[r];
            for j in k..n {
                acc += y[j] * t[r][j];
            }
            acc
        };
        if lo > 0 && t[lo][lo - 1] != 0.0 {
            let p = lo - 1;
            let (r1, r2) = (res(p, y), res(lo, y));
            let m = [
                [s - t[p][p], C64::new(-t[p][lo], 0.0)],
                [C64::new(-t[lo][p], 0.0), s - t[lo][lo]],
            ];
            let (y1, y2) = solve2(m, [r1, r2], &pivot);
            (y[p], y[lo]) = (y1, y2);
            k = p;
        } else {
            y[lo] = res(lo, y) / pivot(s - t[lo][lo]);
            k = lo;
        }
    }
}

/// y (sI − T[from.., from..]) = rhs for a row vector y, top down: the
/// transpose of [`solve_upper`] on the trailing block.
fn solve_lower<const S: usize>(
    t: &[[f64; S]; S],
    s: C64,
    from: usize,
    y: &mut [C64; S],
    smin: f64,
) {
    let pivot = |p: C64| floor_pivot(p, smin);
    let mut k = from;
    while k < S {
        let res = |c: usize, y: &[C64; S]| {
            let mut acc = y[c];
            for i in from..k {
                acc += y[i] * t[i][c];
            }
            acc
        };
        if k + 1 < S && t[k + 1][k] != 0.0 {
            let q = k + 1;
            let (r1, r2) = (res(k, y), res(q, y));
            // Columns k and q of y(sI − T): the transposed 2 × 2 block.
            let m = [
                [s - t[k][k], C64::new(-t[q][k], 0.0)],
                [C64::new(-t[k][q], 0.0), s - t[q][q]],
            ];
            let (y1, y2) = solve2(m, [r1, r2], &pivot);
            (y[k], y[q]) = (y1, y2);
            k += 2;
        } else {
            y[k] = res(k, y) / pivot(s - t[k][k]);
            k += 1;
        }
    }
}

/// `p`, or `smin` where |p| < smin (LAPACK `dtrevc`'s perturbation).
fn floor_pivot(p: C64, smin: f64) -> C64 {
    if p.norm_sqr() < smin * smin {
        C64::new(smin, 0.0)
    } else {
        p
    }
}

/// A 2 × 2 complex system by elimination with partial pivoting.
fn solve2(mut m: [[C64; 2]; 2], mut r: [C64; 2], pivot: &impl Fn(C64) -> C64) -> (C64, C64) {
    if m[1][0].norm_sqr() > m[0][0].norm_sqr() {
        m.swap(0, 1);
        r.swap(0, 1);
    }
    let m11 = pivot(m[0][0]);
    let mu = m[1][0] / m11;
    let y2 = (r[1] - mu * r[0]) / pivot(m[1][1] - mu * m[0][1]);
    let y1 = (r[0] - m[0][1] * y2) / m11;
    (y1, y2)
}

/// The eigenvalues of T's diagonal block at `p` (2 × 2 when `two`), each with
/// whether it stands for a complex pair, and how many there are.
fn block_eigenvalues<const S: usize>(
    t: &[[f64; S]; S],
    p: usize,
    two: bool,
) -> ([(C64, bool); 2], usize) {
    let mut lambdas = [(C64::default(), false); 2];
    let count = if two {
        let q = p + 1;
        let (a, bb, cc, d) = (t[p][p], t[p][q], t[q][p], t[q][q]);
        let half = 0.5 * (a - d);
        let disc = half * half + bb * cc;
        let mean = 0.5 * (a + d);
        if disc < 0.0 {
            lambdas[0] = (C64::new(mean, (-disc).sqrt()), true);
            1
        } else {
            let r = disc.sqrt();
            lambdas[0] = (C64::new(mean + r, 0.0), false);
            lambdas[1] = (C64::new(mean - r, 0.0), false);
            2
        }
    } else {
        lambdas[0] = (C64::new(t[p][p], 0.0), false);
        1
    };
    (lambdas, count)
}

/// The right (column) and left (row) eigenvectors v, w of T for the
/// eigenvalue λ of its diagonal block at `p`: the block's own null vectors,
/// extended by back substitution above and forward substitution beside it.
fn eigenvectors<const S: usize>(
    t: &[[f64; S]; S],
    p: usize,
    two: bool,
    lambda: C64,
    smin: f64,
) -> ([C64; S], [C64; S]) {
    let mut v = [C64::default(); S];
    let mut w = [C64::default(); S];
    if two {
        let q = p + 1;
        let (a, bb, cc, d) = (t[p][p], t[p][q], t[q][p], t[q][q]);
        // (B − λI)u = 0 and w(B − λI) = 0 from either row/column.
        let u1 = [C64::new(bb, 0.0), lambda - a];
        let u2 = [lambda - d, C64::new(cc, 0.0)];
        let u = if norm2(&u1) >= norm2(&u2) { u1 } else { u2 };
        let w1 = [C64::new(cc, 0.0), lambda - a];
        let w2 = [lambda - d, C64::new(bb, 0.0)];
        let wb = if norm2(&w1) >= norm2(&w2) { w1 } else { w2 };
        (v[p], v[q], w[p], w[q]) = (u[0], u[1], wb[0], wb[1]);
        for i in 0..p {
            v[i] = u[0] * t[i][p] + u[1] * t[i][q];
        }
        for j in q + 1..S {
            w[j] = wb[0] * t[p][j] + wb[1] * t[q][j];
        }
        solve_upper(t, lambda, p, &mut v, smin);
        solve_lower(t, lambda, q + 1, &mut w, smin);
    } else {
        v[p] = C64::new(1.0, 0.0);
        w[p] = C64::new(1.0, 0.0);
        for i in 0..p {
            v[i] = C64::new(t[i][p], 0.0);
        }
        for j in p + 1..S {
            w[j] = C64::new(t[p][j], 0.0);
        }
        solve_upper(t, lambda, p, &mut v, smin);
        solve_lower(t, lambda, p + 1, &mut w, smin);
    }
    (v, w)
}

impl ModalForm {
    /// The partial fractions of y_i(s) = c_i (sI − T)⁻¹ b, i < m, for a
    /// quasi-triangular T. `None` if an eigenvector pair is degenerate
    /// (w v = 0) or anything is not finite.
    pub fn new<const S: usize>(
        t: &[[f64; S]; S],
        b: &[f64; S],
        c: &[[f64; S]; MAX_OUTPUTS],
        m: usize,
    ) -> Option<ModalForm> {
        let tmax = t.iter().flatten().fold(0.0f64, |a, v| a.max(v.abs()));
        let smin = (f64::EPSILON * tmax).max(f64::MIN_POSITIVE);
        let mut form = ModalForm {
            n_poles: 0,
            m,
            poles: [Pole::default(); MAX_STATES],
            residues: [[C64::default(); MAX_STATES]; MAX_OUTPUTS],
            rho: [[C64::default(); MAX_STATES]; MAX_OUTPUTS],
            kappa: 1.0,
        };
        let mut p = 0;
        while p < S {
            let two = p + 1 < S && t[p + 1][p] != 0.0;
            let (lambdas, count) = block_eigenvalues(t, p, two);
            for &(lambda, pair) in &lambdas[..count] {
                let (v, w) = eigenvectors(t, p, two, lambda, smin);
                form.add_pole(b, c, lambda, pair, &v, &w)?;
            }
            p += if two { 2 } else { 1 };
        }
        form.with_rho()
    }

    /// Add the pole λ with right and left eigenvectors v, w: its residues
    /// c_i v · w b / w v and its condition number; `None` when w v is degenerate,
    /// κ not finite, or λ not in the open left half-plane.
    fn add_pole<const S: usize>(
        &mut self,
        b: &[f64; S],
        c: &[[f64; S]; MAX_OUTPUTS],
        lambda: C64,
        pair: bool,
        v: &[C64; S],
        w: &[C64; S],
    ) -> Option<()> {
        let wv: C64 = (0..S).map(|j| w[j] * v[j]).sum();
        let wb: C64 = (0..S).map(|j| w[j] * b[j]).sum();
        let wv_norm = wv.norm_sqr().sqrt();
        let kappa = (norm2(v) * norm2(w)).sqrt() / wv_norm;
        if !(kappa.is_finite() && wv_norm > 0.0) {
            return None;
        }
        if !(lambda.re < 0.0) {
            return None;
        }
        let k = self.n_poles;
        self.poles[k] = Pole { lambda, pair };
        self.kappa = self.kappa.max(kappa);
        for (i, ci) in c.iter().enumerate().take(self.m) {
            let cv: C64 = (0..S).map(|j| v[j] * ci[j]).sum();
            self.residues[i][k] = cv * wb / wv;
        }
        self.n_poles += 1;
        Some(())
    }

    /// Fill ρ_ik = r_ik · y_i(−λ_k); `None` when a residue or ρ is not finite.
    fn with_rho(mut self) -> Option<ModalForm> {
        let m = self.m;
        for i in 0..m {
            for k in 0..self.n_poles {
                let yi = self.response(i, -self.poles[k].lambda);
                self.rho[i][k] = self.residues[i][k] * yi;
            }
        }
        let finite = |z: &C64| z.re.is_finite() && z.im.is_finite();
        let ok = self.rho[..m]
            .iter()
            .chain(&self.residues[..m])
            .all(|row| row[..self.n_poles].iter().all(finite));
        ok.then_some(self)
    }

    /// The poles (one per real eigenvalue and per complex pair).
    pub fn poles(&self) -> &[Pole] {
        &self.poles[..self.n_poles]
    }

    /// The largest eigenvalue condition number.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }

    /// y_i(s) for complex s from the partial fractions.
    pub fn response(&self, i: usize, s: C64) -> C64 {
        let mut y = C64::default();
        for (k, pole) in self.poles().iter().enumerate() {
            let r = self.residues[i][k];
            y += r / (s - pole.lambda);
            if pole.pair {
                y += r.conj() / (s - pole.lambda.conj());
            }
        }
        y
    }

    /// |y_i(jω)|² for the first `out.len()` outputs, sharing the pole
    /// factors (for choosing among peak-search nodes; see [`Self::response`]).
    pub fn psd_unscaled(&self, w: f64, out: &mut [f64]) {
        let s = C64::new(0.0, w);
        let mut u = [(C64::default(), C64::default()); MAX_STATES];
        for (slot, pole) in u.iter_mut().zip(self.poles()) {
            *slot = (
                (s - pole.lambda).inv(),
                if pole.pair {
                    (s - pole.lambda.conj()).inv()
                } else {
                    C64::default()
                },
            );
        }
        for (i, slot) in out.iter_mut().enumerate() {
            let mut y = C64::default();
            for (k, pole) in self.poles().iter().enumerate() {
                let r = self.residues[i][k];
                y += r * u[k].0;
                if pole.pair {
                    y += r.conj() * u[k].1;
                }
            }
            *slot = y.norm_sqr();
        }
    }

    /// G = |y_i(jω)|² and dG/dω, d²G/dω²: with u = 1/(jω − λ),
    /// y' = −j Σ r u², y'' = −2 Σ r u³, G' = 2 Re(ȳ y'), G'' = 2(|y'|² + Re(ȳ y'')).
    pub fn psd_derivatives(&self, i: usize, w: f64) -> (f64, f64, f64) {
        let s = C64::new(0.0, w);
        let (mut y, mut y1, mut y2) = (C64::default(), C64::default(), C64::default());
        let mut add = |r: C64, lambda: C64| {
            let u = (s - lambda).inv();
            let ru = r * u;
            y += ru;
            y1 += ru * u;
            y2 += ru * u * u;
        };
        for (k, pole) in self.poles().iter().enumerate() {
            let r = self.residues[i][k];
            add(r, pole.lambda);
            if pole.pair {
                add(r.conj(), pole.lambda.conj());
            }
        }
        let y1 = y1 * C64::new(0.0, -1.0);
        let y2 = y2 * -2.0;
        let g = y.norm_sqr();
        let g1 = 2.0 * (y.conj() * y1).re;
        let g2 = 2.0 * (y1.norm_sqr() + (y.conj() * y2).re);
        (g, g1, g2)
    }

    /// The maximiser of |y_i(jω)|² in [a, b] near `x0` (a ≤ x0 ≤ b): Newton's
    /// method on G', safeguarded by bisection on its sign (a step that
    /// leaves the bracket, or G'' ≥ 0, bisects). At most [`MAX_NEWTON`]
    /// steps; stops when a step is below 1e-13 of ω. `None` where G' or G''
    /// is not finite (u³ overflows for |jω − λ| below ~1e-103).
    pub fn refine_max(&self, i: usize, mut a: f64, mut b: f64, x0: f64) -> Option<f64> {
        let mut x = x0;
        for _ in 0..MAX_NEWTON {
            let (_, g1, g2) = self.psd_derivatives(i, x);
            if !(g1.is_finite() && g2.is_finite()) {
                return None;
            }
            if g1 > 0.0 {
                a = x;
            } else {
                b = x;
            }
            let newton = x - g1 / g2;
            let next = if g2 < 0.0 && newton > a && newton < b {
                newton
            } else {
                0.5 * (a + b)
            };
            let step = (next - x).abs();
            x = next;
            if step <= 1e-13 * x.abs() || b - a <= 1e-13 * x.abs() {
                break;
            }
        }
        Some(x)
    }

    /// Σ_k Re ρ_ik = c_i X c_iᵀ, the whole-axis integral / 2π.
    pub fn total(&self, i: usize) -> f64 {
        self.poles()
            .iter()
            .zip(&self.rho[i])
            .map(|(p, r)| p.weight() * r.re)
            .sum()
    }

    /// Whether [`Self::total`] agrees with the Lyapunov values `lyap[i]` =
    /// c_i X c_iᵀ of the first `lyap.len()` outputs to `tol` relative: a check of the residues
    /// against an independent solve.
    pub fn totals_agree(&self, lyap: &[f64], tol: f64) -> bool {
        (0..lyap.len().min(self.m)).all(|i| {
            let t = self.total(i);
            (t - lyap[i]).abs() <= tol * lyap[i].abs() && t.is_finite()
        })
    }

    /// ΔE_k of every pole over [ω1, ω2] (see the module doc), into `out`.
    pub fn log_increments(&self, w1: f64, w2: f64, out: &mut [C64]) {
        for (slot, pole) in out.iter_mut().zip(self.poles()) {
            *slot = log_increment(-pole.lambda, w1, w2);
        }
    }

    /// ∫_{ω1}^{ω2} |y_i(jω)|² dω from the increments of [`Self::log_increments`],
    /// or `None` where the guard does not hold (see the module doc).
    pub fn band(&self, i: usize, increments: &[C64]) -> Option<f64> {
        guarded_sum(self.poles(), &self.rho[i], increments, self.kappa)
    }

    /// ∫_{ω1}^{ω2} |W(jω)|²|y_i(jω)|² dω for the weighting `w` written in
    /// f = ω/omega_scale, into `out[i]` for the first `out.len()` outputs;
    /// false (and `out` unspecified) where the cascade's poles collide or the
    /// guard does not hold for one of them.
    pub fn weighted(
        &self,
        w: &WeightedRmsSpec,
        omega_scale: f64,
        w1: f64,
        w2: f64,
        out: &mut [f64],
    ) -> bool {
        let Some(weighting) = Weighting::new(w, omega_scale) else {
            return false;
        };
        let n = self.n_poles;
        let total = n + weighting.n_poles;
        let mut poles = [Pole::default(); MAX_POLES];
        let mut inc = [C64::default(); MAX_POLES];
        let mut w_at_pole = [C64::default(); MAX_POLES];
        let mut w_at_mirror = [C64::default(); MAX_POLES];
        poles[..n].copy_from_slice(self.poles());
        for (j, (pole, _)) in weighting.poles().iter().enumerate() {
            poles[n + j] = *pole;
        }
        for k in 0..total {
            inc[k] = log_increment(-poles[k].lambda, w1, w2);
            w_at_pole[k] = weighting.eval(poles[k].lambda);
            w_at_mirror[k] = weighting.eval(-poles[k].lambda);
        }
        for (i, slot) in out.iter_mut().enumerate() {
            let mut rho = [C64::default(); MAX_POLES];
            for k in 0..total {
                // Residue of W·y_i at the pole, times (W·y_i)(−pole).
                let res = if k < n {
                    self.residues[i][k] * w_at_pole[k]
                } else {
                    weighting.poles[k - n].1 * self.response(i, poles[k].lambda)
                };
                rho[k] = res * w_at_mirror[k] * self.response(i, -poles[k].lambda);
            }
            match guarded_sum(&poles[..total], &rho[..total], &inc[..total], self.kappa) {
                Some(v) => *slot = v,
                None => return false,
            }
        }
        true
    }
}

/// Σ_k Re[ρ_k (−j) ΔE_k] (pairs twice), if the guard holds.
fn guarded_sum(poles: &[Pole], rho: &[C64], inc: &[C64], kappa: f64) -> Option<f64> {
    let (mut sum, mut mag) = (0.0, 0.0);
    for ((p, r), e) in poles.iter().zip(rho).zip(inc) {
        let wt = p.weight();
        sum += wt * (r.re * e.im + r.im * e.re);
        mag += wt * (r.norm_sqr() * e.norm_sqr()).sqrt();
    }
    let ok = sum.is_finite() && mag.is_finite() && GUARD_EPS * kappa * mag <= TOLERANCE * sum.abs();
    ok.then_some(sum)
}

fn norm2<const L: usize>(v: &[C64; L]) -> f64 {
    v.iter().map(|z| z.norm_sqr()).sum()
}

/// ΔE = [ln(z + jω) − ln(z − jω)]_{ω1}^{ω2} for Re z > 0, in a form that does
/// not cancel: with z = x + jy scaled by s = |x| + |y| + ω2 (ΔE is scale
/// invariant), P(ω) = x² + (y + ω)², M(ω) = x² + (y − ω)²,
///
/// ```text
///   Re ΔE = ½ log1p(u),   u = (dP·M1 − P1·dM)/(P1·M2),   dP = P2 − P1 = Δ(2y + ω1 + ω2), dM = M2 − M1 = Δ(ω1 + ω2 − 2y)
///   Re ΔE = ½ ln(P2·M1/(P1·M2))   where u ≤ −½
///   Im ΔE = arg(A·B̄),   A = x² + (y + ω1)(y + ω2) + jΔx,   B = x² + (y − ω1)(y − ω2) − jΔx
/// ```
///
/// (Δ = ω2 − ω1; atan a2 − atan a1 = arg((1 + j a2)(1 − j a1)), and Im E(ω)
/// rises from 0 to π with ω ≥ 0, so Im ΔE ∈ (0, π) and one atan2 gives it).
/// The second form is taken where the ratio 1 + u is below ½: an edge next
/// to a lightly damped resonance (P2 or M2 ≈ x²), where 1 + u formed from u
/// would lose the small ratio (an error growing as the square of the
/// resonance's sharpness: 5e-8 relative at ζ = 1e-5 with ω2 at the
/// resonance, 6e-4 at ζ = 1e-7); there the ratio itself, from P2 and M2
/// evaluated directly, is accurate, and its logarithm, at least ln 2 in
/// size, does not cancel. ΔE is then within a few ε of its condition in z,
/// ω1, ω2 (`tests/kernel_math.rs` states it and checks the kernels'
/// copy; the unit test below checks this one against 50-digit values).
pub fn log_increment(z: C64, w1: f64, w2: f64) -> C64 {
    let s = z.re.abs() + z.im.abs() + w2.abs();
    let (x, y, w1, w2) = (z.re / s, z.im / s, w1 / s, w2 / s);
    let d = w2 - w1;
    let x2 = x * x;
    let p1 = x2 + (y + w1) * (y + w1);
    let m1 = x2 + (y - w1) * (y - w1);
    let p2 = x2 + (y + w2) * (y + w2);
    let m2 = x2 + (y - w2) * (y - w2);
    let (dp, dm) = (d * (2.0 * y + w1 + w2), d * (w1 + w2 - 2.0 * y));
    // ln(P2 M1 / (P1 M2)), P2 M1 − P1 M2 = dP·M1 − P1·dM.
    let u = (dp * m1 - p1 * dm) / (p1 * m2);
    let re = if u > -0.5 {
        0.5 * u.ln_1p()
    } else {
        0.5 * ((p2 * m1) / (p1 * m2)).ln()
    };
    // arg A − arg B with A = (x² + (y+ω1)(y+ω2)) + jΔx, B = (x² + (y−ω1)(y−ω2)) − jΔx:
    // the true value lies in (0, π), so it is arg(A·B̄).
    // Re(A·B̄) = a_r b_r − Δ²x², Im(A·B̄) = Δx(a_r + b_r) = 2Δx(x² + y² + ω1ω2) > 0.
    let a_r = x2 + (y + w1) * (y + w2);
    let b_r = x2 + (y - w1) * (y - w2);
    let im = 2.0 * d * x * (x2 + y * y + w1 * w2);
    C64::new(re, im.atan2(a_r * b_r - d * d * x2))
}

/// The relative condition number of [`log_increment`] in its arguments, each
/// perturbed by one rounding (|δz| ≤ ε|z|, |δω| ≤ εω): from the logarithms,
/// Σ_e Σ_± (|z| + ω_e)/|z ± jω_e| over |ΔE|, and from the edges' difference
/// (ω1 and ω2 are scaled before ω2 − ω1 is taken) ω2/(ω2 − ω1). An edge next
/// to a lightly damped resonance, or a band of relative width δ, is ill
/// conditioned in any precision; a one-third-octave band away from a
/// resonance has a condition of a few. Both backends' ΔE are within a few ε
/// of it (the tests below and `tests/kernel_math.rs`).
pub fn log_increment_condition(z: C64, w1: f64, w2: f64) -> f64 {
    let logs: f64 = [w1, w2]
        .iter()
        .flat_map(|&w| [1.0, -1.0].map(|s| (z.norm() + w) / (z + C64::new(0.0, s * w)).norm()))
        .sum();
    logs / log_increment(z, w1, w2).norm() + w2 / (w2 - w1)
}

/// The poles of the weighting `spec` in s of ω̃ = omega_scale·f with their
/// residues (the ride kernel's closed-form W_k); `None` where the closed
/// form does not apply (see `Weighting::new`).
pub fn weighting_partial_fractions(
    spec: &WeightedRmsSpec,
    omega_scale: f64,
) -> Option<Vec<(Pole, C64)>> {
    Weighting::new(spec, omega_scale).map(|w| w.poles().to_vec())
}

/// A weighting W(s) = Π N_q(s)/D_q(s) in the Laplace variable s of ω =
/// omega_scale·f (jf = s/omega_scale), with its poles and residues.
struct Weighting<'a> {
    spec: &'a WeightedRmsSpec,
    omega_scale: f64,
    n_poles: usize,
    poles: [(Pole, C64); MAX_WEIGHTING_POLES],
}

impl<'a> Weighting<'a> {
    /// `None` if W is improper (the cascade would not be strictly proper),
    /// has too many poles, or two of its poles coincide.
    fn new(spec: &'a WeightedRmsSpec, omega_scale: f64) -> Option<Weighting<'a>> {
        let mut wt = Weighting {
            spec,
            omega_scale,
            n_poles: 0,
            poles: [(Pole::default(), C64::default()); MAX_WEIGHTING_POLES],
        };
        // Degree of q0 + q1 x + q2 x² from (q1, q2).
        let degree = |q1: f64, q2: f64| {
            if q2 != 0.0 {
                2
            } else {
                usize::from(q1 != 0.0)
            }
        };
        let (mut num, mut den) = (0, 0);
        for q in &spec.biquads {
            num += degree(q[1], q[2]);
            den += degree(q[4], q[5]);
        }
        if num > den || den > MAX_WEIGHTING_POLES {
            return None;
        }
        for (qi, q) in spec.biquads.iter().enumerate() {
            let (d0, d1, d2) = (q[3], q[4], q[5]);
            // Roots x of d0 + d1 x + d2 x² (x = jf); one per complex pair.
            let mut roots = [(C64::default(), false); 2];
            let count = if d2 != 0.0 {
                let disc = d1 * d1 - 4.0 * d0 * d2;
                if disc < 0.0 {
                    roots[0] = (C64::new(-d1, (-disc).sqrt()) / (2.0 * d2), true);
                    1
                } else {
                    // The root of larger modulus first, the other from the product.
                    let big = -(d1 + d1.signum() * disc.sqrt()) / (2.0 * d2);
                    roots[0] = (C64::new(big, 0.0), false);
                    roots[1] = (C64::new(d0 / (d2 * big), 0.0), false);
                    2
                }
            } else if d1 != 0.0 {
                roots[0] = (C64::new(-d0 / d1, 0.0), false);
                1
            } else {
                0
            };
            for &(x, pair) in &roots[..count] {
                let s = x * omega_scale;
                if !(s.re < 0.0) {
                    return None;
                }
                // Res = N_q(s)/D_q'(s) · Π_{q' ≠ q} W_q'(s), D_q'(s) = (d1 + 2 d2 x)/omega_scale.
                let dprime = (C64::new(d1, 0.0) + x * (2.0 * d2)) / omega_scale;
                let mut r = biquad(&q[..3], x) / dprime;
                for (qj, other) in spec.biquads.iter().enumerate() {
                    if qj != qi {
                        r *= biquad(&other[..3], x) / biquad(&other[3..], x);
                    }
                }
                if !(r.re.is_finite() && r.im.is_finite()) {
                    return None;
                }
                wt.poles[wt.n_poles] = (Pole { lambda: s, pair }, r);
                wt.n_poles += 1;
            }
        }
        Some(wt)
    }

    fn poles(&self) -> &[(Pole, C64)] {
        &self.poles[..self.n_poles]
    }

    /// W(s).
    fn eval(&self, s: C64) -> C64 {
        let x = s / self.omega_scale;
        self.spec
            .biquads
            .iter()
            .map(|q| biquad(&q[..3], x) / biquad(&q[3..], x))
            .product()
    }
}

/// q0 + q1 x + q2 x².
fn biquad(q: &[f64], x: C64) -> C64 {
    (x * q[2] + q[1]) * x + q[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1/(s + a): ∫ = (1/a)[atan(ω/a)].
    #[test]
    fn first_order_lag_band() {
        let a = 0.7;
        let mut t = [[0.0; 1]; 1];
        t[0][0] = -a;
        let mut c = [[0.0; 1]; MAX_OUTPUTS];
        c[0][0] = 1.0;
        let form = ModalForm::new(&t, &[1.0], &c, 1).unwrap();
        assert!((form.total(0) - 0.5 / a).abs() < 1e-15);
        let mut inc = [C64::default(); 1];
        form.log_increments(0.3, 2.0, &mut inc);
        let got = form.band(0, &inc).unwrap();
        let exact = ((2.0 / a).atan() - (0.3 / a).atan()) / a;
        assert!((got - exact).abs() < 1e-15 * exact, "{got} vs {exact}");
    }

    /// ΔE against 50-digit values (mpmath, from the same f64 arguments) for
    /// poles with ζ = 1e-3, 1e-5, 1e-7 (either sign of Im z) and bands with an
    /// edge at or next to the resonance: within 4 ε of ΔE's condition number
    /// ([`log_increment_condition`]). Before the ratio form these were
    /// off by up to 6e-4.
    #[test]
    fn log_increment_near_a_resonance_matches_50_digit_values() {
        // (Re z, Im z, ω1, ω2, Re ΔE, Im ΔE)
        #[rustfmt::skip]
        const CASES: [(f64, f64, f64, f64, f64, f64); 36] = [
            (0.001, -0.999999499999875, 0.5, 1.0, -6.502291031984281, 1.5694629942516558),
            (0.001, -0.999999499999875, 0.8, 0.999999, -5.4036872555651065, 1.5653519114472114),
            (0.001, -0.999999499999875, 1.0, 1.26, 5.438473191078938, 1.5665077213650656),
            (0.001, -0.999999499999875, 0.0, 1.0, -7.600902209541989, 1.5707963267948666),
            (0.001, -0.999999499999875, 0.999, 1.0, -0.3468235902695128, 0.7856483510329442),
            (0.001, -0.999999499999875, 1.0, 1.001, 0.3463235902902607, 0.7851483507620853),
            (0.001, 0.999999499999875, 0.5, 1.0, 6.502291031984281, 1.5694629942516558),
            (0.001, 0.999999499999875, 0.8, 0.999999, 5.4036872555651065, 1.5653519114472114),
            (0.001, 0.999999499999875, 1.0, 1.26, -5.438473191078938, 1.5665077213650656),
            (0.001, 0.999999499999875, 0.0, 1.0, 7.600902209541989, 1.5707963267948666),
            (0.001, 0.999999499999875, 0.999, 1.0, 0.3468235902695128, 0.7856483510329442),
            (0.001, 0.999999499999875, 1.0, 1.001, -0.3463235902902607, 0.7851483507620853),
            (1e-05, -0.99999999995, 0.5, 1.0, -11.107460356948176, 1.5707829934619777),
            (1e-05, -0.99999999995, 0.8, 0.999999, -10.00387289880422, 1.471083180351882),
            (1e-05, -0.99999999995, 1.0, 1.26, 10.043634185198657, 1.5707534404772867),
            (1e-05, -0.99999999995, 0.0, 1.0, -12.206072645505174, 1.5707963267953102),
            (1e-05, -0.99999999995, 0.999, 1.0, -4.605720258522435, 1.5608016621099456),
            (1e-05, -0.99999999995, 1.0, 1.001, 4.604720358429001, 1.5607916631065173),
            (1e-05, 0.99999999995, 0.5, 1.0, 11.107460356948176, 1.5707829934619777),
            (1e-05, 0.99999999995, 0.8, 0.999999, 10.00387289880422, 1.471083180351882),
            (1e-05, 0.99999999995, 1.0, 1.26, -10.043634185198657, 1.5707534404772867),
            (1e-05, 0.99999999995, 0.0, 1.0, 12.206072645505174, 1.5707963267953102),
            (1e-05, 0.99999999995, 0.999, 1.0, 4.605720258522435, 1.5608016621099456),
            (1e-05, 0.99999999995, 1.0, 1.001, -4.604720358429001, 1.5607916631065173),
            (1e-07, -0.999999999999995, 0.5, 1.0, -15.712630542850164, 1.5707961934215995),
            (1e-07, -0.999999999999995, 0.8, 0.999999, -12.306457500679459, 0.09966815853849931),
            (1e-07, -0.999999999999995, 1.0, 1.26, 14.648804370267554, 1.5707958979716883),
            (1e-07, -0.999999999999995, 0.0, 1.0, -16.811242831518264, 1.5707963267549327),
            (1e-07, -0.999999999999995, 0.999, 1.0, -9.210840502012868, 1.570696376780278),
            (1e-07, -0.999999999999995, 1.0, 1.001, 9.209840501939416, 1.5706962768601818),
            (1e-07, 0.999999999999995, 0.5, 1.0, 15.712630542850164, 1.5707961934215995),
            (1e-07, 0.999999999999995, 0.8, 0.999999, 12.306457500679459, 0.09966815853849931),
            (1e-07, 0.999999999999995, 1.0, 1.26, -14.648804370267554, 1.5707958979716883),
            (1e-07, 0.999999999999995, 0.0, 1.0, 16.811242831518264, 1.5707963267549327),
            (1e-07, 0.999999999999995, 0.999, 1.0, 9.210840502012868, 1.570696376780278),
            (1e-07, 0.999999999999995, 1.0, 1.001, -9.209840501939416, 1.5706962768601818),
        ];
        for (x, y, w1, w2, re, im) in CASES {
            let z = C64::new(x, y);
            let want = C64::new(re, im);
            let got = log_increment(z, w1, w2);
            let cond = log_increment_condition(z, w1, w2);
            let err = (got - want).norm() / want.norm();
            assert!(
                err <= 4.0 * f64::EPSILON * cond,
                "{z} [{w1}, {w2}]: {got} vs {want} (relative {err:e}, condition {cond:e})"
            );
        }
    }

    /// ΔE against the principal logarithms where those do not cancel.
    #[test]
    fn log_increment_matches_principal_logs() {
        for &(x, y) in &[(0.3, 0.0), (1e-3, 2.0), (2.0, -5.0), (1e-6, 1.0)] {
            let z = C64::new(x, y);
            let e = |w: f64| (z + C64::new(0.0, w)).ln() - (z - C64::new(0.0, w)).ln();
            for &(w1, w2) in &[(0.1, 0.9), (0.5, 3.0), (1.5, 40.0)] {
                let got = log_increment(z, w1, w2);
                let want = e(w2) - e(w1);
                assert!(
                    (got - want).norm() < 1e-13 * (1.0 + want.norm()),
                    "{z} [{w1}, {w2}]: {got} vs {want}"
                );
            }
        }
    }
}
