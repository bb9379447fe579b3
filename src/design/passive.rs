//! The passive winglet suspension's spring and damper optimiser (report eq. 23–24).
//!
//! The report chose K1, K2, B1, B2 by a four-variable gradient search on
//! J = Σ Z(n,n)·(rms y_n)² with Z(n,n) = 1/y_n,max², ḧ_max = 0.01 g at the c.g. and
//! Δδ_max = 0.33 in on both gaps, no weight on winglet deflections or pitch
//! acceleration. Here a Nelder–Mead search (argmin) over log K, log B minimises the
//! same J (Lyapunov mean squares) from several starts. An unstable trial point is
//! rejected (cost +∞) before any Lyapunov solve.
//!
//! Left unconstrained, this cost (which does not weigh winglet deflection) is
//! lowest for free-floating winglets: K → 0 and B2 → 0, with hull modes whose time
//! constants run to days. The search is therefore confined, as the report's
//! "local search around this optimum" was, to a box of `box_factor` either side of
//! the vehicle file's values, and a trial point whose slowest mode decays more
//! slowly than `max_time_constant_s` is rejected like an unstable one. Whether
//! the optimum lies on the box is reported.
use argmin::core::{CostFunction, Executor, State};
use argmin::solver::neldermead::NelderMead;

use crate::numeric::eig::{eigenvalues, spectral_abscissa};
use crate::numeric::NumericError;
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{outputs, passive, Quantity, Springs};

/// ḧ_max of eq. 24 (g).
pub const ACCEL_MAX_G: f64 = 0.01;
/// Δδ_max of eq. 24 (in).
pub const GAP_MAX_IN: f64 = 0.33;

/// Where the optimiser may look.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct SearchBounds {
    /// K and B stay within [x/box_factor, x·box_factor] of the vehicle file's x.
    pub box_factor: f64,
    /// Trial points with a slower mode (s) are rejected.
    pub max_time_constant_s: f64,
}

impl Default for SearchBounds {
    fn default() -> Self {
        SearchBounds {
            box_factor: 10.0,
            max_time_constant_s: 60.0,
        }
    }
}

/// The report's passive cost J for a spring/damper set, or None if unstable.
pub fn passive_cost(v: &Vehicle, springs: &Springs) -> Result<Option<f64>, NumericError> {
    passive_cost_within(v, springs, f64::INFINITY)
}

/// J, or None if unstable or if a mode decays more slowly than `max_time_constant_s`.
pub fn passive_cost_within(
    v: &Vehicle,
    springs: &Springs,
    max_time_constant_s: f64,
) -> Result<Option<f64>, NumericError> {
    if ![springs.k1, springs.k2, springs.b1, springs.b2]
        .iter()
        .all(|x| x.is_finite() && *x > 0.0)
    {
        return Ok(None);
    }
    let sys = passive(v, springs);
    let slowest = -spectral_abscissa(&eigenvalues(&sys.a)?);
    if !(slowest > 0.0) || v.flight.tau_dynamic_s / slowest > max_time_constant_s {
        return Ok(None);
    }
    let cg = Station {
        name: "cg".into(),
        x: v.geometry.x_cg,
    };
    let cov = match sys.covariance() {
        Ok((cov, _)) => cov,
        Err(NumericError::Unstable { .. }) => return Ok(None),
        Err(e) => return Err(e),
    };
    let mut j = 0.0;
    for out in outputs(v, &sys, &[cg]) {
        let weight = match out.quantity {
            Quantity::Accel(_) => 1.0 / ACCEL_MAX_G.powi(2),
            Quantity::GapLe | Quantity::GapTe => 1.0 / GAP_MAX_IN.powi(2),
            Quantity::Dw1 | Quantity::Dw2 => 0.0,
        };
        j += weight * out.rms(&cov).powi(2);
    }
    Ok(Some(j))
}

struct Problem<'a> {
    vehicle: &'a Vehicle,
    centre: [f64; 4],
    bounds: SearchBounds,
    /// The first numerical failure of a cost evaluation. The cost itself is then
    /// +∞: argmin's Nelder–Mead unwraps the costs of its initial simplex, so an
    /// `Err` there would be a panic. `optimise` returns the failure after the run.
    failure: &'a std::cell::RefCell<Option<NumericError>>,
}

fn springs_of(logp: &[f64]) -> Springs {
    Springs {
        k1: logp[0].exp(),
        k2: logp[1].exp(),
        b1: logp[2].exp(),
        b2: logp[3].exp(),
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let half_width = self.bounds.box_factor.ln();
        if p.iter()
            .zip(&self.centre)
            .any(|(x, c)| (x - c).abs() > half_width)
        {
            return Ok(f64::INFINITY);
        }
        let s = springs_of(p);
        match passive_cost_within(self.vehicle, &s, self.bounds.max_time_constant_s) {
            Ok(c) => Ok(c.unwrap_or(f64::INFINITY)),
            Err(e) => {
                self.failure.borrow_mut().get_or_insert(e);
                Ok(f64::INFINITY)
            }
        }
    }
}

/// One optimiser run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PassiveRun {
    pub start: Springs,
    pub best: Springs,
    pub cost: f64,
    pub iterations: u64,
    pub converged: bool,
    /// Names of the parameters whose optimum lies on the search box.
    pub on_box: Vec<&'static str>,
}

/// The optimiser's answer: the best of several starts, and every run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PassiveOptimum {
    pub best: Springs,
    pub cost: f64,
    pub on_box: Vec<&'static str>,
    pub bounds: SearchBounds,
    pub runs: Vec<PassiveRun>,
}

/// Starting points: the vehicle file's springs and dampers, and that set scaled
/// by 1/4 and 4 in turn, springs and dampers separately (inside the default box).
pub fn default_starts(v: &Vehicle) -> Vec<Springs> {
    let s = Springs::of(v);
    let mut out = vec![s];
    for (fk, fb) in [
        (0.25, 1.0),
        (4.0, 1.0),
        (1.0, 0.25),
        (1.0, 4.0),
        (0.25, 4.0),
    ] {
        out.push(Springs {
            k1: s.k1 * fk,
            k2: s.k2 * fk,
            b1: s.b1 * fb,
            b2: s.b2 * fb,
        });
    }
    out
}

/// Minimise the report's cost from each start; the result is the best run.
pub fn optimise(
    v: &Vehicle,
    starts: &[Springs],
    bounds: SearchBounds,
    max_iters: u64,
) -> Result<PassiveOptimum, NumericError> {
    let f = Springs::of(v);
    let centre = [f.k1.ln(), f.k2.ln(), f.b1.ln(), f.b2.ln()];
    let mut runs = Vec::new();
    let failure = std::cell::RefCell::new(None);
    for start in starts {
        let x0 = vec![start.k1.ln(), start.k2.ln(), start.b1.ln(), start.b2.ln()];
        let mut simplex = vec![x0.clone()];
        for i in 0..4 {
            let mut x = x0.clone();
            x[i] += 0.5;
            simplex.push(x);
        }
        let solver = NelderMead::new(simplex)
            .with_sd_tolerance(1e-10)
            .map_err(|e| NumericError::NoStabilisingSolution(e.to_string()))?;
        let res = Executor::new(
            Problem {
                vehicle: v,
                centre,
                bounds,
                failure: &failure,
            },
            solver,
        )
        .configure(|s| s.max_iters(max_iters))
        .run();
        if let Some(e) = failure.borrow_mut().take() {
            return Err(e);
        }
        let res = match res {
            Ok(r) => r,
            Err(e) => match e.downcast::<NumericError>() {
                Ok(a) => return Err(a),
                Err(e) => {
                    return Err(NumericError::NoStabilisingSolution(format!(
                        "optimiser failed: {e}"
                    )))
                }
            },
        };
        let state = res.state();
        let best = state.get_best_param().cloned().unwrap_or(x0);
        let cost = state.get_best_cost();
        let iterations = state.get_iter();
        let on_box = ["K1", "K2", "B1", "B2"]
            .iter()
            .zip(best.iter().zip(&centre))
            .filter(|(_, (x, c))| (*x - *c).abs() > bounds.box_factor.ln() * 0.999)
            .map(|(n, _)| *n)
            .collect();
        runs.push(PassiveRun {
            start: *start,
            best: springs_of(&best),
            cost,
            iterations,
            converged: iterations < max_iters && cost.is_finite(),
            on_box,
        });
    }
    let best = runs
        .iter()
        .filter(|r| r.cost.is_finite())
        .min_by(|a, b| a.cost.total_cmp(&b.cost))
        .ok_or_else(|| {
            NumericError::NoStabilisingSolution("no start gave a stable passive suspension".into())
        })?;
    Ok(PassiveOptimum {
        best: best.best,
        cost: best.cost,
        on_box: best.on_box.clone(),
        bounds,
        runs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unstable_and_nonpositive_points_are_rejected() {
        let v = Vehicle::tracv_1977();
        let mut s = Springs::of(&v);
        s.b1 = -1.0;
        assert_eq!(passive_cost(&v, &s).unwrap(), None);
    }

    #[test]
    fn optimiser_does_not_lose_to_its_start() {
        let v = Vehicle::tracv_1977();
        let start = Springs::of(&v);
        let j0 = passive_cost(&v, &start).unwrap().unwrap();
        let opt = optimise(&v, &[start], SearchBounds::default(), 300).unwrap();
        assert!(opt.cost <= j0, "{} > {j0}", opt.cost);
        // The optimum is a stable design whose cost re-evaluates to the reported value.
        let j = passive_cost(&v, &opt.best).unwrap().unwrap();
        assert!((j - opt.cost).abs() <= 1e-9 * j);
        // ... inside the box, with every mode faster than the bound.
        for (x, c) in [(opt.best.k1, start.k1), (opt.best.b2, start.b2)] {
            assert!(x <= c * 10.0 * 1.0001 && x >= c / 10.0 / 1.0001);
        }
        assert!(passive_cost_within(&v, &opt.best, 60.0).unwrap().is_some());
    }
}
