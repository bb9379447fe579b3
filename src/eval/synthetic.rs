//! Seeded synthetic parametric systems with known nominal eigenvalues, the
//! inputs of the GPU-vs-CPU comparisons (`tests/gpu_vs_cpu.rs`).
//!
//! [`synthetic_system`] builds a TRACV-sized parametric family with *known*
//! nominal eigenvalues: A₀ = V Λ V⁻¹ with Λ block-diagonal (2×2 blocks
//! [[σ, ω], [−ω, σ]] and 1×1 blocks σ) and V = I + ½R well conditioned, so the
//! nominal spectrum is placed exactly; a linear term δ₁·c·I shifts every
//! eigenvalue by c·δ₁, which moves the least-damped mode (σ = −0.05) across the
//! imaginary axis inside the swept range, so sweeps contain stable and unstable
//! points. Further random linear terms (identity and reciprocal variables, on A
//! and C) and pair terms δ_k δ_l make S(p) a genuine degree-2 polynomial.
use crate::analysis::iso2631::Weighting;
use crate::eval::metrics::{GridAxis, RideSpec};
use crate::eval::ride::WeightedRmsSpec;
use crate::family::parametric::{ParametricSystem, Term, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Dense n×n inverse by Gauss–Jordan with partial pivoting (V is well
/// conditioned by construction; `None` if singular).
fn invert(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let m = nalgebra::DMatrix::from_row_slice(n, n, a);
    let inv = m.try_inverse()?;
    Some((0..n * n).map(|k| inv[(k / n, k % n)]).collect())
}

/// Nominal eigenvalues of [`synthetic_system`] for `n` states and `seed`:
/// pairs σ ± jω (σ ∈ [−1, −0.1], ω ∈ [0.5, 3]), a real σ if n is odd, and the
/// first pair (or the real) at σ = −0.05.
pub fn synthetic_eigenvalues(n: usize, seed: u64) -> Vec<(f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0001);
    let mut eigs = Vec::with_capacity(n);
    while eigs.len() + 2 <= n {
        let sigma = if eigs.is_empty() {
            -0.05
        } else {
            rng.random_range(-1.0..-0.1)
        };
        let omega: f64 = rng.random_range(0.5..3.0);
        eigs.push((sigma, omega));
        eigs.push((sigma, -omega));
    }
    if eigs.len() < n {
        let sigma = if eigs.is_empty() {
            -0.05
        } else {
            rng.random_range(-1.0..-0.1)
        };
        eigs.push((sigma, 0.0));
    }
    eigs
}

/// The parameter ranges [`synthetic_system`] is meant to be swept over:
/// even parameters identity, centre 1, range [0.5, 1.5] (linear axes); odd
/// parameters reciprocal (dampers), centre 1/2, range [1, 4] (log axes).
pub fn synthetic_axes(n_params: usize, steps: &[u32]) -> (Vec<GridAxis>, Vec<f64>) {
    let nominal: Vec<f64> = (0..n_params)
        .map(|k| if k % 2 == 0 { 1.0 } else { 2.0 })
        .collect();
    let axes = steps
        .iter()
        .enumerate()
        .take(n_params)
        .map(|(k, &s)| {
            if k % 2 == 0 {
                GridAxis {
                    param: k,
                    lo: 0.5,
                    hi: 1.5,
                    steps: s,
                    log: false,
                }
            } else {
                GridAxis {
                    param: k,
                    lo: 1.0,
                    hi: 4.0,
                    steps: s,
                    log: true,
                }
            }
        })
        .collect();
    (axes, nominal)
}

/// A random parametric family with known nominal eigenvalues (see the module
/// doc): n states, m outputs, `n_params` ≥ 1 swept parameters.
pub fn synthetic_system(n: usize, m: usize, n_params: usize, seed: u64) -> ParametricSystem {
    let n = n.clamp(1, 8);
    let m = m.min(8);
    let n_params = n_params.clamp(1, 64);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let eigs = synthetic_eigenvalues(n, seed);
    let mut lambda = vec![0.0; n * n];
    let mut k = 0;
    while k < n {
        let (s, w) = eigs[k];
        if w != 0.0 && k + 1 < n {
            lambda[k * n + k] = s;
            lambda[k * n + k + 1] = w;
            lambda[(k + 1) * n + k] = -w;
            lambda[(k + 1) * n + k + 1] = s;
            k += 2;
        } else {
            lambda[k * n + k] = s;
            k += 1;
        }
    }
    let mut v = vec![0.0; n * n];
    let vinv = loop {
        for (idx, x) in v.iter_mut().enumerate() {
            let r: f64 = rng.random_range(-1.0..1.0);
            *x = if idx / n == idx % n { 1.0 } else { 0.0 } + 0.5 * r;
        }
        if let Some(inv) = invert(&v, n) {
            break inv;
        }
    };
    let mul = |a: &[f64], b: &[f64]| -> Vec<f64> {
        (0..n * n)
            .map(|ij| {
                (0..n)
                    .map(|l| a[(ij / n) * n + l] * b[l * n + ij % n])
                    .sum()
            })
            .collect()
    };
    let a0 = mul(&mul(&v, &lambda), &vinv);
    let mut nominal = a0;
    for _ in 0..m * n {
        nominal.push(rng.random_range(-1.0..1.0));
    }
    let noise: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let vars: Vec<(VarMap, f64)> = (0..n_params)
        .map(|k| {
            if k % 2 == 0 {
                (VarMap::Identity, 1.0)
            } else {
                (VarMap::Reciprocal, 0.5)
            }
        })
        .collect();
    let mut terms = Vec::new();
    // δ₁ · 0.3 · I: every eigenvalue moves by 0.3 δ₁, δ₁ ∈ [−0.5, 0.5].
    for i in 0..n {
        terms.push(Term::linear((i * n + i) as u32, 0, 0.3));
    }
    let entries = (n + m) * n;
    for var in 1..=n_params as u32 {
        for _ in 0..n.max(2) {
            let entry = rng.random_range(0..entries) as u32;
            terms.push(Term::linear(
                entry,
                var as usize - 1,
                rng.random_range(-0.08..0.08),
            ));
        }
    }
    for a in 2..=n_params as u32 {
        for _ in 0..2 {
            let entry = rng.random_range(0..n * n) as u32;
            let b = rng.random_range(1..a);
            terms.push(Term::pair(
                entry,
                a as usize - 1,
                b as usize - 1,
                rng.random_range(-0.05..0.05),
            ));
        }
    }
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: m,
        nominal,
        noise,
        vars,
        terms,
    }
}

/// Ride metrics like the TRACV study's: peak search over 0.1–30 Hz
/// (ω̃ = 2π f with τ_D = 1 s), all PSD scales 1, the first `n_accel` outputs
/// accelerations judged in one-third-octave bands 0.5–25 Hz against a flat
/// limit of 0.01, and their W_k-weighted rms over 0.5–80 Hz.
pub fn synthetic_ride(n_outputs: usize, n_accel: usize) -> RideSpec {
    let mut bands = Vec::new();
    let mut centre: f64 = 0.5;
    let edge = 2f64.powf(1.0 / 6.0);
    while centre <= 25.0 {
        bands.push((centre / edge, centre * edge, 0.01));
        centre *= edge * edge;
    }
    // Contiguous: each band starts exactly where the last ended.
    for k in 1..bands.len() {
        bands[k].0 = bands[k - 1].1;
    }
    RideSpec::new(
        (0.1, 30.0),
        2.0 * std::f64::consts::PI,
        vec![1.0; n_outputs],
        n_accel.min(n_outputs),
        &bands,
        Some(WeightedRmsSpec::new(Weighting::Wk, 0.5, 80.0, 1.0)),
    )
    .expect("the synthetic ride specification is valid")
}
