//! `ridesweep bench --design`: the speed of `design robust` on the TRACV's
//! eight stability derivatives ±10 % (`sweeps/certify-stability-derivatives.toml`,
//! 256 corners): worst-case cost evaluations per second at the LMI design's
//! gain, on the CPU (one Lyapunov solve per point, `design_tuned::CostPoint`,
//! rayon) and batched on the sweep's backends (the closed loop's rms by the
//! sweep kernels, `ride_plan::batched_candidates`: 256 corners and 16384
//! samples), then the time of `design robust --method lmi` and `--method
//! tuned` end to end (design and certification of both designs, each
//! certified interval stopped at 30 s). A
//! benchmark: it asserts nothing.
use std::time::Instant;

use rayon::prelude::*;
use serde_json::{json, Value};

use ridesweep::robust::design_lmi::lmi_design;
use ridesweep::robust::design_plant::DesignPlant;
use ridesweep::robust::design_tuned::{initial_points, CostPoint};
use ridesweep::robust::ride_plan::batched_candidates;
use ridesweep::robust::robust_design::{design_box, design_robust_batched, DesignOptions, Method};
use ridesweep::robust::subbox::SubBox;
use ridesweep::sweep::backends::{open_backend, BackendChoice, PrecisionChoice};
use ridesweep::sweep::plan::Plan;
use ridesweep::sweep::run::Backend;

use super::{print_json, CliError, CliResult};

const BOX: &str = include_str!("../../sweeps/certify-stability-derivatives.toml");

/// Every backend present: the CPU, and the GPU in f64 unless `cpu_only`.
fn backends(cpu_only: bool) -> Vec<Backend> {
    let mut v = vec![Backend::Cpu];
    if !cpu_only {
        match open_backend(
            BackendChoice::Gpu,
            PrecisionChoice::F64,
            None,
            &mut Vec::new(),
        ) {
            Ok(b) => v.push(b),
            Err(e) => eprintln!("note: no f64 GPU backend: {e}"),
        }
    }
    v
}

pub fn run(cpu_only: bool, json_only: bool) -> CliResult {
    let plan =
        Plan::from_toml(BOX, "certify-stability-derivatives", None).map_err(CliError::other)?;
    let plant = DesignPlant::new(&plan.family, &plan.source)?;
    let (nominal, axes) = design_box(&plan)?;
    let mut results = Vec::new();
    let k = match lmi_design(&plant, &nominal, &axes)? {
        Ok(d) => d.gain,
        Err(_) => {
            return Err(CliError::other(anyhow::anyhow!(
                "the bench box has no LMI design"
            )))
        }
    };
    // CPU: S of the tuning (nominal, corners, 256 samples), evaluated 8 times.
    let points: Vec<CostPoint> = initial_points(&nominal, &axes, 256)
        .iter()
        .map(|p| CostPoint::new(&plant, p))
        .collect();
    let reps = 8;
    let start = Instant::now();
    for _ in 0..reps {
        let _: Vec<Option<f64>> = points.par_iter().map(|p| p.cost(&k)).collect();
    }
    let per_s = (reps * points.len()) as f64 / start.elapsed().as_secs_f64();
    results.push(report_rate(
        "cpu (Lyapunov, rayon)",
        &rayon_threads(),
        per_s,
        "worst-case cost",
        json_only,
    ));
    let family = plant.with_gain(&k)?;
    let plan_k = Plan {
        family,
        ..plan.clone()
    };
    let (mut lo, mut hi) = (nominal.clone(), nominal.clone());
    for a in &axes {
        lo[a.param] = a.nominal - a.below;
        hi[a.param] = a.nominal + a.above;
    }
    let whole = SubBox { lo, hi };
    for mut b in backends(cpu_only) {
        // One warm-up (the GPU compiles its kernels), then the measurement.
        batched_candidates(&plan_k, &whole, &mut b)?;
        let c = batched_candidates(&plan_k, &whole, &mut b)?;
        let per_s = c.summary.points as f64 / c.summary.elapsed_s;
        results.push(report_rate(
            &format!("{} batched (sweep kernels, rms)", b.name()),
            &b.adapter(),
            per_s,
            "closed-loop rms",
            json_only,
        ));
    }
    let mut results = Vec::new();
    // Each certified interval stops at 30 s, as the guide's measurement does.
    let mut opts = DesignOptions::default();
    opts.ride.time_limit = Some(std::time::Duration::from_secs(30));
    for method in [Method::Lmi, Method::Tuned] {
        let start = Instant::now();
        let mut batch = Backend::Cpu;
        let r = design_robust_batched(
            &plan,
            &DesignOptions { method, ..opts },
            Some(&mut batch),
            &mut |_| {},
        )?;
        let elapsed = start.elapsed().as_secs_f64();
        let c = r.robust.cost.as_ref();
        if !json_only {
            println!(
                "design robust --method {:<5} TRACV 8 derivatives +-10 %: {elapsed:.1} s ({:.1} s finding the gain), worst-case cost [{}, {}], baseline margin {:.3}",
                format!("{method:?}").to_lowercase(),
                r.design_s,
                c.map_or("-".into(), |c| format!("{:.6}", c.lower)),
                c.and_then(|c| c.upper).map_or("-".into(), |u| format!("{u:.6}")),
                r.baseline.margin_lower.unwrap_or(f64::NAN)
            );
        }
        results.push(json!({"what": "design robust", "method": method, "elapsed_s": elapsed,
            "design_s": r.design_s, "cost": c.map(|c| json!({"nominal": c.nominal, "lower": c.lower, "upper": c.upper})),
            "tuning": r.tuning.as_ref().map(|t| json!({"iterations": t.iterations, "evaluations": t.evaluations, "points": t.points}))}));
    }
    if json_only {
        print_json(&json!({ "results": results }));
    }
    Ok(())
}

fn rayon_threads() -> String {
    format!("{} threads", rayon::current_num_threads())
}

fn report_rate(backend: &str, adapter: &str, per_s: f64, what: &str, json_only: bool) -> Value {
    if !json_only {
        println!(
            "{backend:<36} {adapter:<34} TRACV 8 derivatives +-10 %: {per_s:>12.4e} {what} evaluations/s"
        );
    }
    json!({"backend": backend, "adapter": adapter, "what": what, "evaluations_per_s": per_s})
}
