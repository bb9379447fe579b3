//! The kernels' hand-written WGSL math against its Rust twins, in both
//! precisions, on lavapipe (or any adapter).
//!
//! This file exists because the closed-form band and W_k integrals of the
//! ride kernel rest on `real_ln`, `real_log1p`, `real_atan2_upper` and
//! `log_increment`, written out in WGSL (f64 has no `Log`/`Atan2` in SPIR-V),
//! and a wrong digit there would otherwise show only as a band that disagrees
//! with the CPU by less than its guard. Seeded random arguments over the
//! whole exponent range each precision's kernels see (the kernels scale their
//! inputs first), plus the hard points: arguments next to 1 and 0, ratios
//! near 1, lightly damped poles (Re z = 1e-7 |z|) and narrow bands
//! (ω2 − ω1 = 1e-9 ω1). Reference values are computed in f64 from the
//! arguments as rounded to the kernel's precision. Each test runs as
//! `NAME::gpu_f32` and `NAME::gpu_f64` (`common::gpu_tests!`: the twins are
//! the CPU's, so there is no CPU variant).
mod common;

use common::TestBackend;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridesweep::eval::gpu::math_probe::{run_math, MathFn};
use ridesweep::eval::gpu::{GpuContext, Precision};
use ridesweep::eval::modal::{log_increment, log_increment_condition};

use nalgebra::Complex;
type C64 = Complex<f64>;

/// The argument as the kernel sees it.
fn rounded(x: f64, precision: Precision) -> f64 {
    match precision {
        Precision::F64 => x,
        Precision::F32 => f64::from(x as f32),
    }
}

/// Largest decimal exponent of the arguments drawn in `precision`.
fn max_exp(precision: Precision) -> f64 {
    match precision {
        Precision::F64 => 300.0,
        Precision::F32 => 37.0,
    }
}

/// Runs `f` on `args` (rounded to `precision`) and returns the worst
/// relative error in units of the precision's ε times the arguments'
/// `condition` number, with its case.
fn worst_error(
    ctx: &GpuContext,
    precision: Precision,
    f: MathFn,
    args: &[[f64; 4]],
    want: impl Fn(&[f64; 4]) -> C64,
    condition: impl Fn(&[f64; 4]) -> f64,
) -> (f64, String) {
    let args: Vec<[f64; 4]> = args
        .iter()
        .map(|a| a.map(|x| rounded(x, precision)))
        .collect();
    let got = run_math(ctx, precision, f, &args).unwrap();
    assert_eq!(got.len(), args.len());
    let mut worst = (0.0f64, String::new());
    for (a, g) in args.iter().zip(&got) {
        let w = want(a);
        let g = C64::new(g[0], g[1]);
        // Exact agreement (an empty band rounded to ω1 = ω2 in f32) is 0.
        let err = if g == w {
            0.0
        } else {
            (g - w).norm() / (w.norm() * precision.epsilon() * condition(a))
        };
        assert!(
            g.re.is_finite() && g.im.is_finite(),
            "{f:?} {precision:?} {a:?}: {g} (want {w})"
        );
        if err.is_nan() || err > worst.0 {
            worst = (err, format!("{a:?}: got {g}, want {w}"));
        }
    }
    worst
}

fn ln_and_log1p_match_libm(backend: TestBackend) {
    let ctx = backend.gpu();
    let ctx = &*ctx;
    let precision = backend.gpu_precision();
    let mut rng = ChaCha8Rng::seed_from_u64(0x1061);
    let e = max_exp(precision);
    let mut ln_args: Vec<[f64; 4]> = (0..4000)
        .map(|_| [10f64.powf(rng.random_range(-e..e)), 0.0, 0.0, 0.0])
        .collect();
    ln_args.extend(
        [
            0.5,
            2.0,
            // real_ln's mantissa range [√½, √2]: its ends.
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::SQRT_2,
            1.0 + 1e-6,
            1.0 - 1e-6,
            3.0,
            1e-30,
            1e30,
        ]
        .map(|x| [x, 0.0, 0.0, 0.0]),
    );
    let (ln_err, ln_case) = worst_error(
        ctx,
        precision,
        MathFn::Ln,
        &ln_args,
        |a| C64::new(a[0].ln(), 0.0),
        |_| 1.0,
    );
    // Arguments next to 0 (where log1p ≈ x), both signs, and up to 1e3.
    let mut l1p_args: Vec<[f64; 4]> = (0..4000)
        .map(|_| {
            let x = 10f64.powf(rng.random_range(-e..3.0));
            let x = if rng.random_bool(0.5) {
                x
            } else {
                -x.min(0.999)
            };
            [x, 0.0, 0.0, 0.0]
        })
        .collect();
    l1p_args.extend([0.3, -0.3, 0.4142, -0.2929, 1e-3, -1e-3].map(|x| [x, 0.0, 0.0, 0.0]));
    let (l1p_err, l1p_case) = worst_error(
        ctx,
        precision,
        MathFn::Log1p,
        &l1p_args,
        |a| C64::new(a[0].ln_1p(), 0.0),
        |_| 1.0,
    );
    eprintln!("{precision:?}: ln {ln_err:.1} ε ({ln_case}); log1p {l1p_err:.1} ε ({l1p_case})");
    // A few ulps (measured ≤ 1.6 ε): the series is summed far below ε
    // (see the shader comments).
    assert!(
        ln_err <= 4.0,
        "{precision:?} ln off by {ln_err} ε at {ln_case}"
    );
    assert!(
        l1p_err <= 4.0,
        "{precision:?} log1p off by {l1p_err} ε at {l1p_case}"
    );
}

fn atan2_matches_libm(backend: TestBackend) {
    let ctx = backend.gpu();
    let ctx = &*ctx;
    let precision = backend.gpu_precision();
    let mut rng = ChaCha8Rng::seed_from_u64(0xA7A2);
    // y/x must stay inside the range: the kernels pass scaled arguments.
    let e = max_exp(precision) / 2.5;
    let mut args: Vec<[f64; 4]> = (0..4000)
        .map(|_| {
            let y = 10f64.powf(rng.random_range(-e..e));
            let x = 10f64.powf(rng.random_range(-e..e));
            let x = if rng.random_bool(0.5) { x } else { -x };
            [y, x, 0.0, 0.0]
        })
        .collect();
    // y = |x| (the branch boundaries), x = 0, x near ±y.
    args.extend([
        [1.0, 1.0, 0.0, 0.0],
        [1.0, -1.0, 0.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [1.0, 1.0 + 1e-6, 0.0, 0.0],
        [1.0, -1.0 + 1e-6, 0.0, 0.0],
        [1e-3, 1.0, 0.0, 0.0],
        [1.0, -1e-3, 0.0, 0.0],
    ]);
    let (err, case) = worst_error(
        ctx,
        precision,
        MathFn::Atan2Upper,
        &args,
        |a| C64::new(a[0].atan2(a[1]), 0.0),
        |_| 1.0,
    );
    eprintln!("{precision:?}: atan2 {err:.1} ε ({case})");
    // Measured ≤ 2.3 ε.
    assert!(err <= 4.0, "{precision:?} atan2 off by {err} ε at {case}");
}

/// ΔE against the CPU's `modal::log_increment` (libm's ln_1p and atan2 on
/// the same formula, in f64): a few ε times `modal::log_increment_condition` (measured
/// ≤ 0.3; the form with log1p alone, before the ratio branch near a
/// resonance, gave 49 in f32), well inside the 450 ε that the closed form's
/// guard (GUARD_EPS) budgets for a whole band sum. Against the f64 twin the
/// f32 kernel shows its own rounding; the f64 kernel rounds as its twin.
fn log_increment_matches_the_cpu_twin(backend: TestBackend) {
    let ctx = backend.gpu();
    let ctx = &*ctx;
    let precision = backend.gpu_precision();
    let mut rng = ChaCha8Rng::seed_from_u64(0xDE17A);
    let mut args: Vec<[f64; 4]> = (0..4000)
        .map(|_| {
            // z = −λ: |z| over six decades, damping ratio 1e-7 … 1,
            // either sign of Im z; a band [ω1, ω2] around |z| or off it,
            // relative width 1e-9 … 10, sometimes from 0.
            let r = 10f64.powf(rng.random_range(-3.0..3.0));
            let zeta = 10f64.powf(rng.random_range(-7.0..0.0));
            let y = r * (1.0 - zeta * zeta).sqrt() * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let w1 = if rng.random_bool(0.1) {
                0.0
            } else {
                r * 10f64.powf(rng.random_range(-2.0..2.0))
            };
            let width = 10f64.powf(rng.random_range(-9.0..1.0));
            let w2 = (w1 * (1.0 + width)).max(r * width);
            [r * zeta, y, w1, w2]
        })
        .collect();
    // A resonance inside a narrow band, and at the band's edge.
    args.extend([
        [1e-7, 1.0, 1.0 - 1e-6, 1.0 + 1e-6],
        [1e-7, 1.0, 1.0, 1.0 + 1e-9],
        [1e-7, -1.0, 0.5, 2.0],
        [1.0, 0.0, 0.0, 1e-3],
    ]);
    let (err, case) = worst_error(
        ctx,
        precision,
        MathFn::LogIncrement,
        &args,
        |a| log_increment(C64::new(a[0], a[1]), a[2], a[3]),
        |a| log_increment_condition(C64::new(a[0], a[1]), a[2], a[3]),
    );
    eprintln!("{precision:?}: log_increment {err:.1} ε ({case})");
    assert!(err <= 4.0, "{precision:?} ΔE off by {err} ε at {case}");
}

common::gpu_tests!(
    ln_and_log1p_match_libm,
    atan2_matches_libm,
    log_increment_matches_the_cpu_twin
);
