//! Throughput measurement of the sweep backends (`ridesweep bench`): the
//! benchmark plans (TRACV's 6-state active and 8-state passive closed loops,
//! or a grid over a model file's first two parameters), the forms a model is
//! measured in (the one the sweep chooses, and expression programs), and the
//! points/s of one backend on one of them. A measurement, never a test: no
//! test times anything.
use std::path::Path;
use std::time::Instant;

use crate::error::Error;
use crate::family::model_parameters;
use crate::lti::model::Model;

use crate::eval::metrics::{GridAxis, MetricSpec, PointSet, RecordLayout};
use crate::family::parametric::ParametricSystem;
use crate::sweep::plan::Plan;
use crate::sweep::run::Backend;
use crate::sweep::spec::{grid_axes, metric_spec};

const ACTIVE: &str = r#"
title = "bench: active closed loop"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.9, 1.0]
steps = 2048
[[axis]]
param = "path.th_r"
scale = [0.9, 1.0]
steps = 2048
[output]
format = "npy"
"#;

const PASSIVE: &str = r#"
title = "bench: passive winglets"
suspension = "passive"
[[axis]]
param = "passive.K1_ftlb_per_rad"
scale = [0.1, 10.0]
steps = 2048
spacing = "log"
[[axis]]
param = "passive.B1_ftlbs_per_rad"
scale = [0.1, 10.0]
steps = 2048
spacing = "log"
[output]
format = "npy"
"#;

/// Points/s over `points` grid points, and the stable fraction (unstable points
/// skip the ride metrics, so the grids are chosen stable: the active one is the
/// corner of the stable region below the nominal gains).
pub fn measure(
    backend: &mut Backend,
    plan: &Plan,
    sys: &ParametricSystem,
    ride: bool,
    points: u64,
) -> Result<(f64, f64), Error> {
    let mut spec: MetricSpec = metric_spec(plan);
    if !ride {
        spec.ride = None;
    }
    spec.eigenvalues = false;
    let axes: Vec<GridAxis> = grid_axes(plan);
    let nominal = plan.family.nominal();
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let chunk = points.min(1 << 18);
    let mut out = vec![0.0; chunk as usize * layout.len()];
    let mut run = |first: u64, count: u64, out: &mut [f64]| {
        let pts = PointSet::Grid {
            axes: &axes,
            nominal: &nominal,
            first,
            count,
        };
        backend
            .evaluate(sys, &spec, &pts, &mut out[..count as usize * layout.len()])
            .map_err(|e| Error::other(anyhow::anyhow!("{e}")))
    };
    run(0, chunk.min(4096), &mut out)?; // warm-up: pipelines, buffers
    let t = Instant::now();
    let mut done = 0;
    let mut stable = 0u64;
    while done < points {
        let n = chunk.min(points - done);
        run(done, n, &mut out)?;
        stable += out[..n as usize * layout.len()]
            .chunks(layout.len())
            .filter(|r| r[RecordLayout::STABLE] == 1.0)
            .count() as u64;
        done += n;
    }
    Ok((
        points as f64 / t.elapsed().as_secs_f64(),
        stable as f64 / points as f64,
    ))
}

/// The benchmark plan of a model file: a 2048² grid of ±10 % over its first
/// two parameters that change the closed loop.
pub fn model_plan(path: &Path) -> Result<(String, Plan), Error> {
    let model = Model::load(path)?;
    let family = model_parameters(&model).map_err(Error::from)?;
    let names = &family.names;
    if names.is_empty() {
        return Err(Error::bad_input(anyhow::anyhow!(
            "{}: no parameter changes the closed loop, so there is nothing to sweep",
            model.source
        )));
    }
    let file = std::fs::canonicalize(path)
        .map_err(|e| Error::other(anyhow::anyhow!("{}: {e}", path.display())))?;
    let mut text = format!(
        "title = \"bench: {}\"\nmodel = {:?}\n[metrics]\nride = {}\n[output]\nformat = \"npy\"\n",
        model.name,
        file.display().to_string(),
        model.noises.len() == 1
    );
    for name in names.iter().take(2) {
        text.push_str(&format!(
            "[[axis]]\nparam = {name:?}\nscale = [0.9, 1.1]\nsteps = 2048\n"
        ));
    }
    let plan = Plan::from_toml(&text, "bench", None).map_err(Error::other)?;
    let label = format!("{}-{}-state", model.name, model.n_states());
    Ok((label, plan))
}

/// The built-in benchmark plans: TRACV's active and passive closed loops.
pub fn tracv_plans() -> Result<Vec<(String, Plan)>, Error> {
    Ok(vec![
        (
            "active-6-state".to_string(),
            Plan::from_toml(ACTIVE, "bench", None).map_err(Error::other)?,
        ),
        (
            "passive-8-state".to_string(),
            Plan::from_toml(PASSIVE, "bench", None).map_err(Error::other)?,
        ),
    ])
}

/// The forms `plan`'s family is measured in: the one a sweep chooses and,
/// for a model whose choice is the polynomial expansion, the same family as
/// expression programs (labelled " (programs)").
pub fn forms(plan: &Plan) -> Result<Vec<(&'static str, ParametricSystem)>, Error> {
    let auto = plan.family.parametric().map_err(Error::other)?;
    let polynomial = auto.programs.is_empty();
    let mut forms = vec![("", auto)];
    if plan.family.model().is_some() && polynomial {
        forms.push((
            " (programs)",
            plan.family.programmed().map_err(Error::other)?,
        ));
    }
    Ok(forms)
}
