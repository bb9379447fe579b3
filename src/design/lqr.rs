//! The active suspension's optimal regulator (report eq. 25–35).
//!
//! The cost is on y = (h̄_v'', θ_v'', gap_LE, gap_TE, δw1, δw2) = M [x; u] with
//! diagonal weights Z, J = ½∫ yᵀ Z y dt (eq. 26–27). Splitting M = [Mₓ Mᵤ]:
//! Q = MₓᵀZMₓ, N = MₓᵀZMᵤ, R = MᵤᵀZMᵤ, and u = G x with
//! G = −R⁻¹ (Nᵀ + Bᵀ P) (eq. 33, G = −Kᵀ), P the stabilising solution of the
//! Riccati equation (eq. 34).
use nalgebra::DMatrix;

use crate::numeric::riccati::{solve_care, RiccatiSolution};
use crate::numeric::NumericError;
use crate::vehicle::file::{Vehicle, Weights};
use crate::vehicle::statespace::{plant, Gains, H_R, TH_R};

/// The cost's output map M = [Mₓ Mᵤ] (6 × 8) in nondimensional units.
pub fn cost_outputs(v: &Vehicle) -> DMatrix<f64> {
    let p = plant(v);
    let xcg = v.geometry.x_cg;
    let ww = v.geometry.winglet_span_ft / v.geometry.chord_ft;
    let mut m = DMatrix::zeros(6, 8);
    for r in 0..2 {
        for c in 0..6 {
            m[(r, c)] = p.a[(r, c)];
        }
        m[(r, 6)] = p.b[(r, 0)];
        m[(r, 7)] = p.b[(r, 1)];
    }
    // gap_LE = 0.707(h̄_r + (W_w/c)δw1) + x̄_cg(θ_r + δw2)
    m[(2, H_R)] = 0.707;
    m[(2, 6)] = 0.707 * ww;
    m[(2, TH_R)] = xcg;
    m[(2, 7)] = xcg;
    // gap_TE = 0.707(h̄_r + (W_w/c)δw1) − (1 − x̄_cg)(θ_r + δw2)
    m[(3, H_R)] = 0.707;
    m[(3, 6)] = 0.707 * ww;
    m[(3, TH_R)] = -(1.0 - xcg);
    m[(3, 7)] = -(1.0 - xcg);
    m[(4, 6)] = 1.0;
    m[(5, 7)] = 1.0;
    m
}

/// The designed regulator.
#[derive(Clone, Debug)]
pub struct Lqr {
    pub gains: Gains,
    pub riccati: RiccatiSolution,
}

/// Design the active suspension's gains from the weights.
pub fn design(v: &Vehicle, weights: &Weights) -> Result<Lqr, NumericError> {
    let p = plant(v);
    let m = cost_outputs(v);
    let z = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&weights.as_array()));
    let mx = m.columns(0, 6).clone_owned();
    let mu = m.columns(6, 2).clone_owned();
    let q = mx.transpose() * &z * &mx;
    let n = mx.transpose() * &z * &mu;
    let r = mu.transpose() * &z * &mu;
    let riccati = solve_care(&p.a, &p.b, &q, &r, &n)?;
    let gains = Gains::from_fn(|r, c| riccati.gain[(r, c)]);
    Ok(Lqr { gains, riccati })
}

/// The vehicle's active gains: the file's explicit `active.gains`, or the LQR design.
pub fn vehicle_gains(v: &Vehicle) -> Result<Gains, NumericError> {
    match v.gains {
        Some(g) => Ok(Gains::from_fn(|r, c| g[r][c])),
        None => Ok(design(v, &v.weights)?.gains),
    }
}
