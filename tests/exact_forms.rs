//! The exact multi-affine forms behind `certify` and the sweep kernels
//! (`family::exact`), tried with model files built to break them:
//! products of many parameters (a pair expansion drops them), rational entries
//! with a pole inside or just outside the box and a narrow bump (random points
//! miss them), squares, p and 1/p together, a non-polynomial output row; and a
//! property test over random expression trees: whenever `certify` says a box
//! is stable, 10⁴ random points and every corner of it are stable on the CPU
//! reference.
use std::path::{Path, PathBuf};
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ridesweep::family::Scope;
use ridesweep::robust::certify::{certify_plan, CertifyOptions, CpuVertices, PlanCertificate};
use ridesweep::robust::dominant_eigenvalue;
use ridesweep::sweep::plan::Plan;

mod common;
use common::cli::BIN;

/// A model `name` with parameters (all nominal 1) and state matrix rows `a`,
/// one output, and a sweep file over `box_` ((param, lo, hi)), both in `dir`.
fn write_case(
    dir: &Path,
    name: &str,
    params: &[&str],
    a: &[Vec<String>],
    box_: &[(&str, f64, f64)],
) -> PathBuf {
    let n = a.len();
    let states: Vec<String> = (1..=n).map(|i| format!("\"x{i}\"")).collect();
    let rows: Vec<String> = a
        .iter()
        .map(|r| {
            let cells: Vec<String> = r.iter().map(|c| format!("\"{c}\"")).collect();
            format!("[{}]", cells.join(", "))
        })
        .collect();
    let c: Vec<String> = (0..n)
        .map(|i| if i == 0 { "1" } else { "0" }.to_string())
        .collect();
    let model = format!(
        "name = \"{name}\"\n[parameters]\n{}\n[system]\nstates = [{}]\noutputs = [\"y\"]\nA = [{}]\nC = [[{}]]\n",
        params.iter().map(|p| format!("{p} = 1.0")).collect::<Vec<_>>().join("\n"),
        states.join(", "),
        rows.join(", "),
        c.join(", ")
    );
    std::fs::write(dir.join(format!("{name}.toml")), model).unwrap();
    let mut sweep = format!("model = \"{name}.toml\"\n");
    for (p, lo, hi) in box_ {
        sweep.push_str(&format!(
            "[[axis]]\nparam = \"{p}\"\nvalue = [{lo:?}, {hi:?}]\nsteps = 2\n"
        ));
    }
    sweep.push_str("[metrics]\nride = false\n");
    let path = dir.join(format!("{name}-sweep.toml"));
    std::fs::write(&path, sweep).unwrap();
    path
}

/// A state matrix of expressions, and a box of (parameter, lo, hi).
type Matrix = Vec<Vec<String>>;
type Box3<'a> = Vec<(&'a str, f64, f64)>;

fn certify_file(path: &Path, opts: &CertifyOptions) -> Result<PlanCertificate, String> {
    let plan = Plan::from_file(path).map_err(|e| e.to_string())?;
    certify_plan(&plan, opts, &mut CpuVertices, &mut |_| {}).map_err(|e| e.to_string())
}

fn names(k: usize) -> Vec<String> {
    (1..=k).map(|i| format!("p{i}")).collect()
}

/// −1 + c Π_{i ≤ k} (p_i − 1), every p_i on [0.99, 3] about 1: unstable from
/// the top corner on, where c (2ν)^k = 1, so the exact margin is
/// (1/c)^{1/k} / 2.
fn product_case(dir: &Path, k: usize, c: f64, scalar: bool) -> (PathBuf, f64) {
    let ps = names(k);
    let prod: Vec<String> = ps.iter().map(|p| format!("({p}-1)")).collect();
    let term = format!("{c:e}*{}", prod.join("*"));
    let a = if scalar {
        vec![vec![format!("-1 + {term}")]]
    } else {
        // [[−1, c Π], [1, −1]]: eigenvalues −1 ± (c Π)^½, the same margin.
        vec![
            vec!["-1".to_string(), term],
            vec!["1".to_string(), "-1".to_string()],
        ]
    };
    let refs: Vec<&str> = ps.iter().map(String::as_str).collect();
    let box_: Vec<(&str, f64, f64)> = refs.iter().map(|p| (*p, 0.99, 3.0)).collect();
    let name = format!("prod{k}{}", if scalar { "" } else { "m" });
    let path = write_case(dir, &name, &refs, &a, &box_);
    (path, (1.0 / c).powf(1.0 / k as f64) / 2.0)
}

#[test]
fn products_of_many_parameters_get_their_exact_margin() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CertifyOptions {
        width: 1e-3,
        time_limit: Some(std::time::Duration::from_secs(120)),
        ..CertifyOptions::default()
    };
    // The case: 16 factors, c = 5e-5 (a pair expansion answered
    // "stable, margin ≥ 1"; the top corner has max Re λ = +2.28).
    let cases = [
        (3, 0.1, true),
        (4, 0.05, false),
        (8, 1e-3, true),
        (16, 5e-5, true),
    ];
    for (k, c, scalar) in cases {
        let (path, exact) = product_case(dir.path(), k, c, scalar);
        let pc = certify_file(&path, &opts).unwrap();
        let cert = &pc.certificate;
        let upper = cert.upper.expect("a counterexample below max_scale");
        println!(
            "{k} factors: exact {exact:.6}, certified [{:.6}, {upper:.6}]",
            cert.lower
        );
        assert!(
            cert.lower <= exact * (1.0 + 1e-12) && exact <= upper * (1.0 + 1e-12),
            "{k} factors: exact margin {exact} outside [{}, {upper}]",
            cert.lower
        );
        assert!(upper - cert.lower <= 1e-3 * upper * (1.0 + 1e-9));
        assert_eq!(cert.stable_for_all, Some(exact >= 1.0), "{k} factors");
    }
}

#[test]
fn a_product_of_sixteen_is_one_monomial_in_both_backends_forms() {
    // The kernels' form keeps the degree-16 monomial (no truncation) and
    // agrees with direct assembly at the top corner, where a pair expansion
    // is off by c·2^16.
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = product_case(dir.path(), 16, 5e-5, true);
    let plan = Plan::from_file(&path).unwrap();
    let sys = plan.family.parametric().unwrap();
    assert!(sys.programs.is_empty());
    assert_eq!(sys.terms.len(), 1);
    assert_eq!(sys.terms[0].degree(), 16);
    let top = vec![3.0; 16];
    let mut s = vec![0.0; sys.nominal.len() + 1];
    sys.evaluate(&top, &mut s);
    let want = plan.family.state_matrix(&top)[(0, 0)];
    assert!(
        (s[0] - want).abs() <= 1e-12 * want.abs(),
        "{} vs {want}",
        s[0]
    );
    assert!((want - (-1.0 + 5e-5 * 65536.0)).abs() < 1e-12);
}

/// Runs the binary's `certify` on `sweep` and returns (exit code, stderr).
fn certify_cli(sweep: &Path) -> (i32, String) {
    let out = Command::new(BIN)
        .args(["certify", "--backend", "cpu", "--sweep"])
        .arg(sweep)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn entries_that_are_not_multi_affine_are_refused_naming_entry_and_parameter() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let row = |a: &str, b: &str| vec![a.to_string(), b.to_string()];
    // (name, A, box, what the message must say)
    let cases: Vec<(&str, Matrix, Box3, &str)> = vec![
        // A pole inside the box, and one just outside it: random points miss
        // both; a rational entry is not multi-affine either way.
        (
            "pole_inside",
            vec![row("-1", "1e-12/(q - 1.370576)"), row("1", "-1")],
            vec![("q", 0.5, 3.0)],
            "divides by an expression of `q`",
        ),
        (
            "pole_outside",
            vec![row("-1", "1e-12/(q - 1.370576)"), row("1", "-1")],
            vec![("q", 0.5, 1.3705)],
            "divides by an expression of `q`",
        ),
        (
            "bump",
            vec![row("-1", "exp(-((q - 1.37)/1e-6)^2)"), row("1", "-1")],
            vec![("q", 0.5, 3.0)],
            "`exp` of an expression of `q`",
        ),
        (
            "square",
            vec![row("-1 + 0.1*q*q", "0"), row("1", "-1")],
            vec![("q", 0.5, 3.0)],
            "`q` enters A[1,1]",
        ),
        (
            "both_ways",
            vec![row("-q", "1"), row("1", "-1/q")],
            vec![("q", 0.5, 3.0)],
            "as q and",
        ),
    ];
    for (name, a, box_, says) in &cases {
        let params: Vec<&str> = box_.iter().map(|b| b.0).collect();
        let path = write_case(d, name, &params, a, box_);
        let (code, err) = certify_cli(&path);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(err.contains(says), "{name}: {err}");
        assert!(
            err.contains("A[") && err.contains("multi-affine"),
            "{name}: {err}"
        );
        // A sweep of the same box runs: its entries become expression programs.
        let plan = Plan::from_file(&path).unwrap();
        let sys = plan.family.parametric().unwrap();
        assert!(!sys.programs.is_empty(), "{name}: a sweep uses programs");
    }
}

#[test]
fn an_output_row_that_is_not_multi_affine_does_not_stop_certify() {
    // C = sqrt(q): certify needs A alone, and A is affine in q.
    let dir = tempfile::tempdir().unwrap();
    let model = "name = \"out\"\n[parameters]\nq = 1.0\n[system]\nstates = [\"x\"]\noutputs = [\"y\"]\nA = [[\"-2 + q\"]]\nC = [[\"sqrt(q)\"]]\n";
    std::fs::write(dir.path().join("out.toml"), model).unwrap();
    let sweep = dir.path().join("out-sweep.toml");
    std::fs::write(
        &sweep,
        "model = \"out.toml\"\n[[axis]]\nparam = \"q\"\nvalue = [0.5, 1.5]\nsteps = 2\n[metrics]\nride = false\n",
    )
    .unwrap();
    let plan = Plan::from_file(&sweep).unwrap();
    let err = plan
        .family
        .exact_form(Scope::Whole)
        .unwrap_err()
        .to_string();
    assert!(err.contains("C[y,1]") && err.contains("`sqrt`"), "{err}");
    let pc = certify_file(&sweep, &CertifyOptions::default()).unwrap();
    // −2 + q is unstable from q = 2: scale (2 − 1)/0.5 = 2 = max_scale.
    assert_eq!(pc.certificate.stable_for_all, Some(true));
    assert!(pc.certificate.lower >= 1.0);
}

/// A random expression of `params` (depth ≤ `depth`): sums, products,
/// quotients, squares and the odd square root.
fn random_expr(rng: &mut ChaCha8Rng, params: &[&str], depth: u32) -> String {
    if depth == 0 || rng.random_bool(0.3) {
        return if rng.random_bool(0.6) {
            params[rng.random_range(0..params.len())].to_string()
        } else {
            format!("{:.2}", rng.random_range(0.1..1.5))
        };
    }
    let a = random_expr(rng, params, depth - 1);
    let b = random_expr(rng, params, depth - 1);
    match rng.random_range(0..20) {
        0..=7 => format!("({a} + {b})"),
        8..=9 => format!("({a} - {b})"),
        10..=16 => format!("({a} * {b})"),
        17 => format!("({a} / {b})"),
        18 => format!("({a})^2"),
        _ => format!("sqrt({a})"),
    }
}

#[test]
fn whenever_certify_says_stable_every_sampled_point_and_corner_is_stable() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0xE4AC7);
    let params = ["a", "b", "c", "d"];
    let opts = CertifyOptions {
        width: 1e-2,
        max_boxes: 4000,
        time_limit: Some(std::time::Duration::from_secs(5)),
        ..CertifyOptions::default()
    };
    let (mut certified, mut refused, mut other) = (0, 0, 0);
    for case in 0..200 {
        let a: Vec<Vec<String>> = (0..2)
            .map(|i| {
                (0..2)
                    .map(|j| {
                        let e = random_expr(&mut rng, &params, 3);
                        let w = rng.random_range(0.05..0.6);
                        if i == j {
                            format!("-2 + {w:.2}*{e}")
                        } else {
                            format!("{w:.2}*{e}")
                        }
                    })
                    .collect()
            })
            .collect();
        let box_: Vec<(&str, f64, f64)> = params
            .iter()
            .map(|p| (*p, rng.random_range(0.3..0.95), rng.random_range(1.05..2.5)))
            .collect();
        let path = write_case(dir.path(), &format!("random{case}"), &params, &a, &box_);
        let plan = match Plan::from_file(&path) {
            Ok(p) => p,
            Err(_) => {
                other += 1;
                continue;
            }
        };
        let pc = match certify_plan(&plan, &opts, &mut CpuVertices, &mut |_| {}) {
            Ok(pc) => pc,
            Err(e) => {
                let e = e.to_string();
                assert!(
                    e.contains("multi-affine") || e.contains("nominal") || e.contains("max-scale"),
                    "case {case}: {e}"
                );
                refused += 1;
                continue;
            }
        };
        if pc.certificate.stable_for_all != Some(true) {
            other += 1;
            continue;
        }
        certified += 1;
        let family = &plan.family;
        let stable = |p: &[f64]| {
            let z = dominant_eigenvalue(&family.state_matrix(p)).expect("converged");
            assert!(
                z.re < 0.0,
                "case {case} {a:?}: certified, but λ = {z} at {p:?}"
            );
        };
        let mut x = vec![0.0; 4];
        for corner in 0..16 {
            for k in 0..4 {
                x[k] = if corner >> k & 1 == 1 {
                    box_[k].2
                } else {
                    box_[k].1
                };
            }
            stable(&x);
        }
        for _ in 0..10_000 {
            for k in 0..4 {
                x[k] = rng.random_range(box_[k].1..=box_[k].2);
            }
            stable(&x);
        }
    }
    println!("random trees: {certified} certified stable, {refused} refused, {other} other");
    assert!(
        certified >= 20 && refused >= 5,
        "{certified} certified, {refused} refused"
    );
}

/// [[−1, s·p·q/2], [(2 − q)/s, −1]] over p ∈ [0.8, 1.2], q ∈ [0.9, 1.1]:
/// eigenvalues −1 ± (p q (2 − q)/2)^½, unstable from p = 2 at q = 1, i.e. at
/// box scale 5 exactly, whatever the diagonal similarity s.
fn scaled_case(dir: &Path, s: f64) -> PathBuf {
    let a = vec![
        vec!["-1".to_string(), format!("{s:e}*0.5*p*q")],
        vec![format!("(2-q)/{s:e}"), "-1".to_string()],
    ];
    let name = format!("scaled{}", s.log10().round());
    write_case(
        dir,
        &name,
        &["p", "q"],
        &a,
        &[("p", 0.8, 1.2), ("q", 0.9, 1.1)],
    )
}

/// Issue 23 §4: a system and its diagonal similarity by 10⁶ get the same
/// interval about the exact margin 5 in about the same number of sub-boxes
/// (before the sub-box test balanced its coordinates, the scaled one reached
/// lower = 0 in 60 s).
#[test]
fn a_diagonal_similarity_does_not_cost_the_proof() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CertifyOptions {
        width: 1e-3,
        max_scale: 6.0,
        time_limit: Some(std::time::Duration::from_secs(60)),
        ..CertifyOptions::default()
    };
    let mut tested = Vec::new();
    for s in [1.0, 1e6, 1e-6] {
        let pc = certify_file(&scaled_case(dir.path(), s), &opts).unwrap();
        let c = &pc.certificate;
        let upper = c.upper.expect("unstable from scale 5");
        println!(
            "s = {s:e}: [{:.6}, {upper:.6}], {} sub-boxes",
            c.lower, c.tested
        );
        assert!(c.stopped.is_none(), "s = {s:e}: {:?}", c.stopped);
        assert!(c.lower <= 5.0 && 5.0 <= upper * (1.0 + 1e-12), "s = {s:e}");
        assert!(upper - c.lower <= 1e-3 * upper * (1.0 + 1e-9), "s = {s:e}");
        tested.push(c.tested as f64);
    }
    let (lo, hi) = tested
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), &t| (l.min(t), h.max(t)));
    assert!(hi <= 2.0 * lo, "sub-boxes tested: {tested:?}");
}

/// Issue 23 §5: when the margin is `max_scale` exactly, the boxes touching
/// the boundary can never be proven; the search still ends, by the width
/// rule with K in place of the absent upper bound.
#[test]
fn a_margin_equal_to_the_maximum_scale_ends() {
    let dir = tempfile::tempdir().unwrap();
    let opts = CertifyOptions {
        width: 1e-3,
        max_scale: 5.0,
        time_limit: Some(std::time::Duration::from_secs(120)),
        ..CertifyOptions::default()
    };
    let pc = certify_file(&scaled_case(dir.path(), 1.0), &opts).unwrap();
    let c = &pc.certificate;
    println!(
        "lower {}, upper {:?}, {} sub-boxes",
        c.lower, c.upper, c.tested
    );
    assert!(c.stopped.is_none(), "{:?}", c.stopped);
    assert!(
        c.lower >= 5.0 * (1.0 - 1e-3) && c.lower <= 5.0,
        "{}",
        c.lower
    );
    assert_eq!(c.stable_for_all, Some(true));
}
