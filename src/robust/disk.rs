//! Disk margins of a state-feedback loop u = K x around x' = A x + B u, as
//! MATLAB's `diskmargin` and python-control's `disk_margins` define them
//! (balanced, skew σ = 0, or any skew σ: the disk of S + (σ − 1)/2 I).
//!
//! This file exists because the gain and phase margins of one loop at a time
//! say little about a multivariable loop, and the 1977 design's robustness is
//! exactly in question. With the loop transfer L (negative-feedback
//! convention: the controller is −K, so L_in = −K (sI − A)⁻¹ B at the plant
//! input and L_out = −(sI − A)⁻¹ B K at the plant output, the state), the
//! sensitivity S = (I + L)⁻¹ and T = I − S, the balanced disk margin is
//!
//! ```text
//!   α = 1 / max_ω μ_Δ( (S − T)/2 ),   gain margin (1 + α/2)/(1 − α/2) (∞ for α ≥ 2),
//!   phase margin 2·atan(α/2)
//! ```
//!
//! with μ over complex scalar perturbations of each channel: |·| for one loop
//! broken at a time (the others closed), and for all channels at once the
//! D-scaled upper bound min_D σ̄(D M D⁻¹) (exact for up to three channels),
//! never above σ̄(M) (D = I is a scaling too).
//!
//! **Where L has poles on the imaginary axis** (an integrator, an undamped
//! oscillator), L is not defined there but S is: the sensitivities are
//! computed from the stable closed loop A_cl = A + BK alone,
//!
//! ```text
//!   S_in(s) = I + K (sI − A_cl)⁻¹ B,    S_out(s) = I + (sI − A_cl)⁻¹ B K,
//! ```
//!
//! (the matrix inversion lemma on (I + L)⁻¹), which are continuous on the
//! whole imaginary axis and equal the limits of (I + L)⁻¹ at L's poles (a
//! scalar integrator's S → 0 at ω = 0). One loop broken at a time, the others
//! closed, has the sensitivity S_ii, the diagonal entry.
//!
//! The maximum over ω is taken on a log grid spanning the eigenvalues'
//! magnitudes (and ω = 0), then refined by golden-section search around the
//! worst grid points (the multiloop bound is scaled by Osborne balancing on
//! the grid and by a coordinate search in log D at the refined points).
use nalgebra::{Complex, DMatrix};

use crate::design::lqr;
use crate::error::Error;
use crate::lti::model::{ControlLaw, Model};
use crate::numeric::eig::eigenvalues;
use crate::numeric::search::golden_max;
use crate::numeric::NumericError;
use crate::vehicle::file::Vehicle;
use crate::vehicle::statespace::{plant, RIGID_STATES};

/// One disk margin and where it is attained.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DiskMargin {
    /// α (balanced disk radius).
    pub disk_margin: f64,
    /// Upper gain limit of the disk, dB (∞ for α ≥ 2).
    pub gain_margin_db: f64,
    /// Phase margin of the disk, degrees.
    pub phase_margin_deg: f64,
    /// Frequency of the worst case, in rad per time unit of the model.
    pub omega: f64,
}

/// The margins at one loop-breaking point.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DiskMargins {
    /// One per channel, the other channels closed.
    pub loops: Vec<DiskMargin>,
    /// All channels perturbed at once.
    pub multiloop: DiskMargin,
}

/// Gain margin (dB) and phase margin (degrees) of a balanced disk of radius α:
/// (1 + α/2)/(1 − α/2) (∞ for α ≥ 2) and 2·atan(α/2) below α = 2
/// ([`disk_gain_phase_skewed`] with σ = 0).
pub fn disk_gain_phase(alpha: f64) -> (f64, f64) {
    disk_gain_phase_skewed(alpha, 0.0)
}

/// Gain margin (dB) and phase margin (degrees) of the disk of radius α and
/// skew σ, as python-control's `disk_margins` defines them: the disk meets the
/// real axis at γ_min = (1 − α(1 − σ)/2)/(1 + α(1 + σ)/2) and γ_max = N/D,
/// N = 1 + α(1 − σ)/2, D = 1 − α(1 + σ)/2 (∞ for D ≤ 0: every larger gain is
/// inside); the gain margin is min(1/γ_min, γ_max) in dB (1/γ_min = ∞ for
/// γ_min ≤ 0), and the phase margin is the angle where the unit circle meets
/// the disk's boundary, cos θ = (1 + γ_min γ_max)/(γ_min + γ_max), written as
/// (D + γ_min N)/(γ_min D + N) so that it is continuous through D = 0 (σ = 1,
/// α = 1: acos(1/2) = 60°, i.e. 2·asin(α/2)); ∞ where the circle misses the
/// boundary (|cos θ| > 1).
pub fn disk_gain_phase_skewed(alpha: f64, skew: f64) -> (f64, f64) {
    let num = 1.0 + 0.5 * alpha * (1.0 - skew);
    let den = 1.0 - 0.5 * alpha * (1.0 + skew);
    let g_min = (1.0 - 0.5 * alpha * (1.0 - skew)) / (1.0 + 0.5 * alpha * (1.0 + skew));
    let lower = if g_min > 0.0 {
        1.0 / g_min
    } else {
        f64::INFINITY
    };
    let upper = if den > 0.0 { num / den } else { f64::INFINITY };
    let g = lower.min(upper);
    let gm = if g.is_finite() {
        20.0 * g.log10()
    } else {
        f64::INFINITY
    };
    let c = (den + g_min * num) / (g_min * den + num);
    let pm = if c.abs() <= 1.0 {
        c.acos().to_degrees()
    } else {
        f64::INFINITY
    };
    (gm, pm)
}

fn margin(peak: f64, omega: f64, skew: f64) -> DiskMargin {
    let alpha = if peak > 0.0 {
        1.0 / peak
    } else {
        f64::INFINITY
    };
    let (gm, pm) = disk_gain_phase_skewed(alpha, skew);
    DiskMargin {
        disk_margin: alpha,
        gain_margin_db: gm,
        phase_margin_deg: pm,
        omega,
    }
}

type CMat = DMatrix<Complex<f64>>;

fn complex(m: &DMatrix<f64>) -> CMat {
    m.map(|x| Complex::new(x, 0.0))
}

/// (jω I − A)⁻¹ X.
fn resolvent(a: &DMatrix<f64>, x: &CMat, omega: f64) -> Option<CMat> {
    let n = a.nrows();
    let m = CMat::from_fn(n, n, |i, j| {
        Complex::new(-a[(i, j)], if i == j { omega } else { 0.0 })
    });
    m.lu().solve(x)
}

/// S + (σ − 1)/2 I of a sensitivity S (for σ = 0 the balanced (S − T)/2).
fn skewed(mut s: CMat, skew: f64) -> CMat {
    for i in 0..s.nrows() {
        s[(i, i)] += Complex::new(0.5 * (skew - 1.0), 0.0);
    }
    s
}

/// σ̄ of a complex matrix.
fn sigma_max(m: &CMat) -> f64 {
    if m.nrows() == 1 && m.ncols() == 1 {
        return m[(0, 0)].norm();
    }
    m.clone()
        .svd(false, false)
        .singular_values
        .iter()
        .fold(0.0, |a: f64, &b| a.max(b))
}

fn scaled(m: &CMat, logd: &[f64]) -> CMat {
    CMat::from_fn(m.nrows(), m.ncols(), |i, j| {
        m[(i, j)] * (logd[i] - logd[j]).exp()
    })
}

/// Osborne balancing of |M| in log D (cheap, an upper bound when used).
fn osborne(m: &CMat) -> Vec<f64> {
    let k = m.nrows();
    let mut logd = vec![0.0f64; k];
    for _ in 0..50 {
        for i in 0..k {
            let (mut r, mut c) = (0.0f64, 0.0f64);
            for j in 0..k {
                if j != i {
                    r += m[(i, j)].norm() * (logd[i] - logd[j]).exp();
                    c += m[(j, i)].norm() * (logd[j] - logd[i]).exp();
                }
            }
            if r > 0.0 && c > 0.0 {
                logd[i] += 0.5 * (c / r).ln();
            }
        }
    }
    logd
}

/// min_D σ̄(D M D⁻¹): Osborne start, then coordinate golden-section search
/// on each log d_i (d_0 fixed), until a sweep improves by less than 1e-10.
fn mu_upper(m: &CMat, refine: bool) -> f64 {
    let k = m.nrows();
    if k == 1 {
        return m[(0, 0)].norm();
    }
    // D = I is a scaling too: the bound never exceeds σ̄(M).
    let plain = sigma_max(m);
    let mut logd = osborne(m);
    let balanced = sigma_max(&scaled(m, &logd));
    let mut best = if balanced <= plain {
        balanced
    } else {
        logd = vec![0.0; k];
        plain
    };
    if !refine {
        return best;
    }
    for _ in 0..40 {
        let before = best;
        for i in 1..k {
            let f = |x: f64| {
                let mut d = logd.clone();
                d[i] = x;
                sigma_max(&scaled(m, &d))
            };
            let (x, v) = golden_min(logd[i] - 4.0, logd[i] + 4.0, 40, f);
            if v < best {
                best = v;
                logd[i] = x;
            }
        }
        if before - best <= 1e-10 * before {
            break;
        }
    }
    best
}

/// Golden-section minimum of `f` on [a, b]: (argmin, min).
fn golden_min(a: f64, b: f64, iters: u32, f: impl Fn(f64) -> f64) -> (f64, f64) {
    let (x, v) = golden_max(a, b, iters, |x| -f(x));
    (x, -v)
}

/// The peak over ω ≥ 0 of `value(ω)`: a log grid over [lo, hi] with ω = 0,
/// then golden-section refinement (in log ω) around the `refine` best points,
/// with `value_fine` there.
fn peak(
    lo: f64,
    hi: f64,
    value: impl Fn(f64) -> f64,
    value_fine: impl Fn(f64) -> f64,
) -> (f64, f64) {
    const N: usize = 2000;
    let grid: Vec<f64> = (0..N)
        .map(|i| lo * (hi / lo).powf(i as f64 / (N - 1) as f64))
        .collect();
    let vals: Vec<f64> = grid.iter().map(|&w| value(w)).collect();
    let mut order: Vec<usize> = (0..N).collect();
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let mut best = (value_fine(0.0), 0.0);
    for &i in order.iter().take(4) {
        let (l, h) = (grid[i.saturating_sub(1)], grid[(i + 1).min(N - 1)]);
        let (x, v) = golden_min(l.ln(), h.ln(), 40, |x| -value_fine(x.exp()));
        if -v > best.0 {
            best = (-v, x.exp());
        }
        let at = value_fine(grid[i]);
        if at > best.0 {
            best = (at, grid[i]);
        }
    }
    best
}

/// A state-feedback loop u = K x around ẋ = A x + B u, with the names of its
/// inputs and states and the seconds per time unit of its eigenvalues.
pub struct FeedbackLoop {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub k: DMatrix<f64>,
    pub inputs: Vec<String>,
    pub states: Vec<String>,
    pub seconds_per_unit: f64,
}

impl FeedbackLoop {
    /// A model file's nominal loop; refused if it has no feedback law.
    pub fn of_model(m: &Model) -> Result<FeedbackLoop, Error> {
        if matches!(m.law, ControlLaw::Open) {
            return Err(Error::bad_input(anyhow::anyhow!(
                "{}: disk margins need a feedback law: add [feedback] K or [lqr]",
                m.source
            )));
        }
        let cl = m.closed_loop(&m.nominal)?;
        let k = cl.gain.expect("a feedback law has a gain");
        Ok(FeedbackLoop {
            a: m.a.eval(&m.nominal),
            b: m.b.eval(&m.nominal),
            k,
            inputs: m.inputs.clone(),
            states: m.states.clone(),
            seconds_per_unit: m.seconds_per_unit,
        })
    }

    /// TRACV's active design: the rigid plant and the report's LQR gain on
    /// the two winglets.
    pub fn tracv_active(v: &Vehicle) -> Result<FeedbackLoop, Error> {
        let p = plant(v);
        let g = lqr::vehicle_gains(v)?;
        Ok(FeedbackLoop {
            a: p.a,
            b: p.b,
            k: DMatrix::from_fn(2, 6, |r, c| g[(r, c)]),
            inputs: vec!["dw1".into(), "dw2".into()],
            states: RIGID_STATES.iter().map(|s| s.to_string()).collect(),
            seconds_per_unit: v.flight.tau_dynamic_s,
        })
    }
}

/// Loop-at-a-time and multiloop disk margins of skew σ (0: balanced) at the
/// plant input and output of u = K x around (A, B). The closed loop A + BK must
/// be stable; σ must be finite (the caller checks).
pub fn disk_margins(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    k: &DMatrix<f64>,
    skew: f64,
) -> Result<(DiskMargins, DiskMargins), NumericError> {
    let cl = a + b * k;
    let ev = eigenvalues(&cl)?;
    let bad: Vec<_> = ev.iter().filter(|z| z.re >= 0.0).copied().collect();
    if !bad.is_empty() {
        return Err(NumericError::Unstable {
            eigenvalues: bad,
            unit: crate::numeric::A_TIME_UNIT,
        });
    }
    let ev_a = eigenvalues(a)?;
    let mags: Vec<f64> = ev
        .iter()
        .chain(&ev_a)
        .map(|z| z.norm())
        .filter(|m| *m > 0.0)
        .collect();
    let lo = 1e-3 * mags.iter().copied().fold(f64::INFINITY, f64::min).min(1.0);
    let hi = 1e3 * mags.iter().copied().fold(0.0, f64::max).max(1.0);
    let (n, m) = (a.nrows(), b.ncols());
    let (kc, bc, bkc) = (complex(k), complex(b), complex(&(b * k)));
    let eye = |d: usize| CMat::identity(d, d);
    // S_in = I + K (jωI − A_cl)⁻¹ B and S_out = I + (jωI − A_cl)⁻¹ B K (module doc).
    let s_in = |w: f64| resolvent(&cl, &bc, w).map(|x| eye(m) + &kc * x);
    let s_out = |w: f64| resolvent(&cl, &bkc, w).map(|x| eye(n) + x);
    let mu_of = |s: Option<CMat>, refine: bool| {
        s.map_or(f64::INFINITY, |s| mu_upper(&skewed(s, skew), refine))
    };
    let multi = |s: &dyn Fn(f64) -> Option<CMat>| {
        let (v, w) = peak(lo, hi, |w| mu_of(s(w), false), |w| mu_of(s(w), true));
        margin(v, w, skew)
    };
    // One channel broken, the others closed: the diagonal entry S_ii.
    let loop_at = |s: &dyn Fn(f64) -> Option<CMat>, i: usize| {
        let v = |w: f64| s(w).map_or(f64::INFINITY, |s| (s[(i, i)] + 0.5 * (skew - 1.0)).norm());
        let (v, w) = peak(lo, hi, v, v);
        margin(v, w, skew)
    };
    let input = DiskMargins {
        loops: (0..m).map(|i| loop_at(&s_in, i)).collect(),
        multiloop: multi(&s_in),
    };
    let output = DiskMargins {
        loops: (0..n).map(|j| loop_at(&s_out, j)).collect(),
        multiloop: multi(&s_out),
    };
    Ok((input, output))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A first-order plant x' = −x + u with u = −k x: L = k/(s + 1), and
    /// (S − T)/2 = (s + 1 − k)/(2(s + 1 + k)), whose peak over ω ≥ 0 is
    /// max(|1 − k|/(1 + k), 1)/2: at ω = 0 for positive feedback (k < 0),
    /// else approached as ω → ∞ (α → 2, the grid ends at 10³ × the poles).
    #[test]
    fn a_first_order_loop_has_its_closed_form_margin() {
        for (kk, tol) in [(-0.5, 1e-12), (3.0, 1e-5)] {
            let a = DMatrix::from_element(1, 1, -1.0);
            let b = DMatrix::from_element(1, 1, 1.0);
            let k = DMatrix::from_element(1, 1, -kk);
            let (inp, out) = disk_margins(&a, &b, &k, 0.0).unwrap();
            let peak = (f64::abs(1.0 - kk) / (1.0 + kk)).max(1.0) / 2.0;
            for m in [&inp.loops[0], &inp.multiloop, &out.loops[0], &out.multiloop] {
                assert!(
                    (m.disk_margin * peak - 1.0).abs() < tol,
                    "{kk}: {m:?} vs {}",
                    1.0 / peak
                );
            }
        }
        let pm = disk_gain_phase(1.0).1;
        assert!(
            (pm - (2.0 * 0.5f64.atan()).to_degrees()).abs() < 1e-12,
            "{pm}"
        );
    }

    /// The skewed formulas tend to the balanced ones as σ → 0, and σ = 1 (the
    /// sensitivity S) gives the geometry of |1 + L| ≥ α.
    #[test]
    fn skewed_gain_and_phase_margins_are_continuous_and_classical() {
        for alpha in [0.01, 0.5, 1.0, 1.9] {
            let (g0, p0) = disk_gain_phase(alpha);
            let (g, p) = disk_gain_phase_skewed(alpha, 1e-9);
            assert!(
                (g - g0).abs() < 1e-6 * g0 && (p - p0).abs() < 1e-6 * p0,
                "{alpha}"
            );
        }
        // σ = 1, α = 0.5: |S| ≤ 2, i.e. |1 + L| ≥ 1/2, so the gain may fall to
        // 2/3 or rise to 2 (margin min(3/2, 2)) and the phase may turn by
        // 2 asin(1/4).
        let (g, p) = disk_gain_phase_skewed(0.5, 1.0);
        assert!((g - 20.0 * 1.5f64.log10()).abs() < 1e-12, "{g}");
        assert!(
            (p - (2.0 * 0.25f64.asin()).to_degrees()).abs() < 1e-12,
            "{p}"
        );
    }
}

#[cfg(test)]
mod data {
    use crate::design::lqr;
    use crate::vehicle::file::Vehicle;
    use crate::vehicle::statespace::plant;

    /// `tests/data/tracv_active_loop.json` (the input of the disk-margin
    /// reference in `tests/data/model_reference.py`) is the built-in active
    /// design's loop (A, B, K; u = K x) as this build assembles it; on a
    /// mismatch the message holds the file's new text.
    #[test]
    fn the_disk_margin_reference_loop_is_the_built_in_design() {
        let v = Vehicle::tracv_1977();
        let p = plant(&v);
        let g = lqr::vehicle_gains(&v).unwrap();
        let rows = |m: &nalgebra::DMatrix<f64>| -> Vec<Vec<f64>> {
            (0..m.nrows())
                .map(|i| m.row(i).iter().copied().collect())
                .collect()
        };
        let k = nalgebra::DMatrix::from_fn(2, 6, |r, c| g[(r, c)]);
        let now = serde_json::json!({"A": rows(&p.a), "B": rows(&p.b), "K": rows(&k)});
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/tracv_active_loop.json"
        );
        let stored: serde_json::Value =
            serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        for key in ["A", "B", "K"] {
            let (a, b): (Vec<Vec<f64>>, Vec<Vec<f64>>) = (
                serde_json::from_value(stored[key].clone()).unwrap(),
                serde_json::from_value(now[key].clone()).unwrap(),
            );
            let same = a
                .iter()
                .flatten()
                .zip(b.iter().flatten())
                .all(|(x, y)| (x - y).abs() <= 1e-13 * y.abs().max(1.0));
            assert!(
                same && a.len() == b.len(),
                "{key} changed; write this to {path} and rerun model_reference.py:\n{now}"
            );
        }
    }
}
