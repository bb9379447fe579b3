//! `certify` against exact answers: interval polynomials in companion form
//! (Kharitonov's theorem gives the exact margin), the real vehicle's 2-D box of
//! critical feedback paths against a dense grid, the GPU vertex kernel against
//! its CPU twin on seeded random systems and boxes, and the command's JSON and
//! refusals.
use std::process::Command;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ridesweep::family::parametric::{ParametricSystem, Term, VarMap};
use ridesweep::robust::certify::{certify_plan, CertifyOptions, CpuVertices};
use ridesweep::robust::dominant_eigenvalue;
use ridesweep::robust::subbox::{
    first_failing_vertex, lyapunov_certificate, CertSystem, SubBox, VertexJob,
};
use ridesweep::sweep::plan::Plan;

mod common;
use common::cli::BIN;
use common::companion::kharitonov_margin;

/// A shipped sweep file, `sweeps/<name>.toml`.
fn shipped_plan(name: &str) -> Plan {
    let path = format!("{}/sweeps/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Plan::from_file(std::path::Path::new(&path)).unwrap()
}

/// `certify` of ā ± r to `width` (two minutes at most).
fn certify_companion(
    abar: &[f64],
    r: &[f64],
    width: f64,
) -> ridesweep::robust::certify::Certificate {
    let opts = CertifyOptions {
        width,
        time_limit: Some(std::time::Duration::from_secs(120)),
        ..CertifyOptions::default()
    };
    common::companion::certify_companion(abar, r, &opts)
}

#[test]
fn interval_polynomials_get_kharitonovs_margin() {
    // (s² + 0.4 s + 4)(s² + 0.6 s + 1): two lightly damped pairs; and a cubic.
    let cases: [(&[f64], &[f64]); 3] = [
        (&[4.0, 2.8, 5.24, 1.0], &[0.3, 0.3, 0.3, 0.3]),
        (&[4.0, 2.8, 5.24, 1.0], &[0.8, 0.1, 0.5, 0.05]),
        (&[6.0, 11.0, 6.0], &[3.0, 4.0, 2.0]),
    ];
    for (abar, r) in cases {
        let exact = kharitonov_margin(abar, r);
        let c = certify_companion(abar, r, 1e-3);
        let upper = c
            .upper
            .expect("a counterexample below the region's scale 2");
        assert!(c.stopped.is_none(), "{abar:?}: {:?}", c.stopped);
        assert!(
            c.lower <= exact && exact <= upper,
            "{abar:?} ± {r:?}: certified [{}, {upper}] does not hold the exact margin {exact}",
            c.lower
        );
        // The search stops at lower = upper (1 − width), up to rounding.
        assert!(
            upper - c.lower <= 1e-3 * upper * (1.0 + 1e-9),
            "{abar:?}: [{}, {upper}]",
            c.lower
        );
        // The counterexample is unstable and lies in the box scaled by upper.
        let x = c.counterexample.unwrap();
        assert!(x.eigenvalue.re > 0.0);
        for i in 0..abar.len() {
            assert!((x.params[i] - abar[i]).abs() <= upper * r[i] * (1.0 + 1e-12));
        }
        eprintln!("Kharitonov {abar:?} ± {r:?}: exact {exact:.6}, certified [{:.6}, {upper:.6}], {} sub-boxes", c.lower, c.tested);
    }
}

#[test]
fn the_vehicles_critical_paths_box_agrees_with_a_dense_grid() {
    let plan = shipped_plan("active-critical-gains");
    let pc = certify_plan(
        &plan,
        &CertifyOptions::default(),
        &mut CpuVertices,
        &mut |_| {},
    )
    .unwrap();
    let c = &pc.certificate;
    let upper = c.upper.unwrap();
    assert!(upper - c.lower <= 1e-3 * upper * (1.0 + 1e-9));
    assert_eq!(
        c.stable_for_all,
        Some(false),
        "the 0..2x box holds unstable points"
    );
    // Dense grid over the box scaled by 2·upper: the smallest scale of an
    // unstable node.
    let steps = 301;
    let span = 2.0 * upper;
    let [ax, ay] = &pc.axes[..] else {
        panic!("two axes")
    };
    let mut first_unstable = f64::INFINITY;
    for i in 0..steps {
        for j in 0..steps {
            let t = |k: usize| -span + 2.0 * span * k as f64 / (steps - 1) as f64;
            let (u, v) = (t(i), t(j));
            let mut p = pc.nominal.clone();
            p[ax.param] = ax.nominal + u * if u >= 0.0 { ax.above } else { ax.below };
            p[ay.param] = ay.nominal + v * if v >= 0.0 { ay.above } else { ay.below };
            let z = dominant_eigenvalue(&plan.family.state_matrix(&p)).unwrap();
            if z.re >= 0.0 {
                first_unstable = first_unstable.min(u.abs().max(v.abs()));
            }
        }
    }
    let spacing = 2.0 * span / (steps - 1) as f64;
    assert!(
        c.lower <= first_unstable,
        "certified lower bound {} above the grid's first instability {first_unstable}",
        c.lower
    );
    assert!(
        upper <= first_unstable + spacing,
        "upper bound {upper} beyond the grid's first instability {first_unstable} + one spacing {spacing}"
    );
}

/// A random stable multi-affine system: A = −(s I) + random L_k and pair terms.
fn random_system(rng: &mut ChaCha8Rng, n: usize, vars: usize) -> ParametricSystem {
    let mut nominal: Vec<f64> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    for i in 0..n {
        nominal[i * n + i] -= 1.5 * n as f64;
    }
    let mut terms = Vec::new();
    for e in 0..n * n {
        for a in 1..=vars {
            if rng.random_bool(0.4) {
                terms.push(Term::linear(e as u32, a - 1, rng.random_range(-2.0..2.0)));
            }
            for b in 1..a {
                if rng.random_bool(0.1) {
                    terms.push(Term::pair(
                        e as u32,
                        a - 1,
                        b - 1,
                        rng.random_range(-1.0..1.0),
                    ));
                }
            }
        }
    }
    let vars = (0..vars)
        .map(|k| {
            if k % 3 == 2 {
                (VarMap::Reciprocal, 1.0)
            } else {
                (VarMap::Identity, 0.0)
            }
        })
        .collect();
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: 0,
        nominal,
        noise: vec![0.0; n],
        vars,
        terms,
    }
}

#[test]
fn the_gpu_vertex_kernel_matches_its_cpu_twin() {
    let mut gpu = match ridesweep::robust::certify_gpu::GpuVertices::open() {
        Ok(g) => g,
        Err(ridesweep::eval::gpu::GpuError::NoAdapter { wanted }) => {
            if std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("RIDESWEEP_REQUIRE_GPU=1 but no GPU adapter was found ({wanted})");
            }
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIPPED: no Vulkan adapter ({wanted})");
            return;
        }
        Err(e) => {
            if std::env::var("RIDESWEEP_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("the f64 GPU vertex backend did not open: {e}");
            }
            eprintln!("SKIPPED: {e}");
            return;
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0xCE27_1F1E);
    let (mut pass, mut fail, mut total) = (0, 0, 0);
    for case in 0..24 {
        let n = 1 + case % 8;
        let vars = 2 + case % 5;
        let psys = random_system(&mut rng, n, vars);
        let sys = CertSystem::new(&psys, if case % 2 == 0 { 0.0 } else { 1e-9 }).unwrap();
        let centre: Vec<f64> = psys
            .vars
            .iter()
            .map(|v| if v.0 == VarMap::Reciprocal { 1.0 } else { 0.0 })
            .collect();
        let mut jobs = Vec::new();
        for _ in 0..40 {
            let size = 10f64.powf(rng.random_range(-1.5..1.0));
            let mut lo = centre.clone();
            let mut hi = centre.clone();
            for k in 0..vars {
                if rng.random_bool(0.85) {
                    let off = rng.random_range(-0.5..0.5) * size;
                    let w = size * rng.random_range(0.2..1.0);
                    let (a, b) = (centre[k] + off - w, centre[k] + off + w);
                    if psys.vars[k].0 == VarMap::Reciprocal {
                        (lo[k], hi[k]) = (a.max(0.2), b.max(0.3));
                    } else {
                        (lo[k], hi[k]) = (a, b);
                    }
                }
            }
            let bx = SubBox { lo, hi };
            if let Some(p) = lyapunov_certificate(&sys, &bx.centre()) {
                jobs.push(VertexJob { bx, p });
            }
        }
        let want: Vec<Option<u64>> = jobs.iter().map(|j| first_failing_vertex(&sys, j)).collect();
        let got = gpu.first_failing_vertices(&sys, &jobs).unwrap();
        assert_eq!(got, want, "case {case}: n = {n}, {vars} variables");
        pass += want.iter().filter(|w| w.is_none()).count();
        fail += want.iter().filter(|w| w.is_some()).count();
        total += jobs.len();
    }
    // Both outcomes must be exercised, or the comparison proves little.
    assert!(
        pass >= total / 5 && fail >= total / 5,
        "{pass} proven, {fail} failing of {total}"
    );
    eprintln!(
        "gpu vs cpu: {total} sub-boxes, {pass} proven, {fail} with a failing vertex: identical"
    );
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(BIN)
        .args(args)
        .env(
            "WGPU_BACKEND",
            std::env::var("WGPU_BACKEND").unwrap_or_default(),
        )
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_command_prints_the_certificate_and_refuses_bad_boxes() {
    let sweeps = concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps");
    let paths = format!("{sweeps}/active-critical-gains.toml");
    let (code, out, err) = run(&["certify", "--sweep", &paths, "--backend", "cpu", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["stable_for_all"], false);
    let (lo, hi) = (
        v["margin"]["lower"].as_f64().unwrap(),
        v["margin"]["upper"].as_f64().unwrap(),
    );
    assert!(
        lo > 0.0 && lo <= hi && hi - lo <= 1e-3 * hi * (1.0 + 1e-9),
        "{v}"
    );
    let ce = &v["counterexample"];
    assert!(ce["eigenvalue"]["re"].as_f64().unwrap() > 0.0);
    assert!(ce["params"]["path.h_r"].is_number() && ce["params"]["path.th_r"].is_number());
    for key in ["proven", "split", "open"] {
        assert!(v["boxes"][key].is_u64(), "boxes.{key}: {v}");
    }
    assert!(v["boxes"]["proven"].as_u64().unwrap() > 0);

    // The same box on the command line gives the same certificate.
    let (code, out, err) = run(&[
        "certify",
        "--box",
        "path.h_r=0,2",
        "--box",
        "path.th_r=0,2",
        "--backend",
        "cpu",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let w: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(w["margin"], v["margin"]);
    assert_eq!(w["counterexample"]["params"], v["counterexample"]["params"]);

    // Refusals: exit 2 and a message naming what to fix.
    let dir = tempfile::tempdir().unwrap();
    let off = dir.path().join("off-nominal.toml");
    std::fs::write(
        &off,
        "title = \"t\"\nsuspension = \"active\"\n[[axis]]\nparam = \"path.h_r\"\nscale = [1.1, 1.3]\nsteps = 4\n",
    )
    .unwrap();
    let off = off.display().to_string();
    let mc = format!("{sweeps}/active-monte-carlo.toml");
    let on_paths = |extra: &[&'static str]| -> Vec<&str> {
        let mut v = vec!["certify", "--sweep", paths.as_str(), "--backend", "cpu"];
        v.extend_from_slice(extra);
        v
    };
    for (args, needle) in [
        (
            vec!["certify", "--sweep", off.as_str(), "--backend", "cpu"],
            "does not contain its nominal",
        ),
        (
            vec!["certify", "--sweep", mc.as_str(), "--backend", "cpu"],
            "grid sweep file",
        ),
        (on_paths(&["--width", "0"]), "--width"),
        (on_paths(&["--max-scale", "0.5"]), "--max-scale"),
        (on_paths(&["--time-limit", "0"]), "--time-limit"),
        (
            vec!["certify", "--box", "path.h_r=0.5", "--backend", "cpu"],
            "NAME=LO,HI",
        ),
        (
            vec!["certify", "--box", "nosuch.x=0.9,1.1", "--backend", "cpu"],
            "unknown parameter",
        ),
        (vec!["certify", "--backend", "cpu"], "--sweep <FILE>|--box"),
        (
            vec![
                "certify",
                "-s",
                "passive",
                "--box",
                "passive.B1_ftlbs_per_rad=0.5,1.5",
                "--backend",
                "cpu",
            ],
            "passive.B1_ftlbs_per_rad enters as its reciprocal",
        ),
    ] {
        let (code, _, err) = run(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn a_time_limit_gives_the_interval_reached_so_far() {
    // The quarter car's damper enters two rows and two columns, so only the
    // Lyapunov test applies and the lower bound grows sub-box by sub-box (the
    // TRACV boxes now finish in a handful).
    let plan = shipped_plan("quarter-car-spring-damper");
    let opts = CertifyOptions {
        width: 1e-6,
        max_boxes: 2000,
        ..CertifyOptions::default()
    };
    let pc = certify_plan(&plan, &opts, &mut CpuVertices, &mut |_| {}).unwrap();
    let c = &pc.certificate;
    assert!(
        c.stopped.as_deref().unwrap().contains("sub-box limit"),
        "{:?}",
        c.stopped
    );
    let upper = c.upper.unwrap();
    assert!(c.lower < upper && c.lower > 0.0, "[{}, {upper}]", c.lower);
    assert!(c.boxes.open > 0);
    // Each parameter alone is never a smaller margin than all together.
    for m in &pc.axis_margins {
        if let Some(alone) = m.alone {
            assert!(
                alone >= c.lower,
                "{}: alone {alone} < certified lower {}",
                m.name,
                c.lower
            );
        }
    }
}
