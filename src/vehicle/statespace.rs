//! State-space assembly of the four suspensions, exactly as RECONSTRUCTION.md
//! writes them (report eq. 5, 19–20, 35, A-18, D-1).
//!
//! Rigid states (dynamic time, heights over chord):
//! x = (h̄_v', θ_v', h̄_r, θ_r, θ_ga', θ_ga), x' = A x + B u + d η,
//! u = (δw1, δw2). Rows 1–2 are x_v'' = −C (x_v' − x_g') − K x_r + F u with
//! x_g' = ((2μ)^½ θ_ga, θ_ga'); rows 3–4 are x_r' = x_v' − x_g'; rows 5–6 the
//! guideway filter of [`crate::vehicle::guideway`]. The passive suspension appends the two
//! winglet deflections as states; the active suspension closes u = G x, the
//! partially blind one keeps only G's columns on h̄_r and θ_r.
use std::fmt;
use std::str::FromStr;

use nalgebra::{DMatrix, DVector, SMatrix};

use crate::analysis::modes::{self, Mode};
use crate::analysis::spectra::FrequencyResponse;
use crate::analysis::transient::{self, History};
use crate::numeric::lyapunov::{self, output_rms};
use crate::numeric::NumericError;
use crate::vehicle::equations::{self, Constants, Equations, Quantities};
use crate::vehicle::file::{Station, Vehicle};

/// Names of the rigid states, as used in gain keys (`gain.dw1.h_r`).
pub const RIGID_STATES: [&str; 6] = ["h_v_dot", "th_v_dot", "h_r", "th_r", "th_ga_dot", "th_ga"];
/// Names of the passive states.
pub const PASSIVE_STATES: [&str; 8] = [
    "h_v_dot",
    "th_v_dot",
    "h_r",
    "th_r",
    "th_ga_dot",
    "th_ga",
    "dw1",
    "dw2",
];
/// Index of h̄_r and θ_r in the state vector (the partially blind feedback).
pub const H_R: usize = 2;
pub const TH_R: usize = 3;

/// Full-state feedback gains u = G x, 2 × 6 (rows δw1, δw2; columns the rigid states).
pub type Gains = SMatrix<f64, 2, 6>;

/// Which suspension a system describes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Suspension {
    Rigid,
    Passive,
    Active,
    Blind,
}

impl Suspension {
    pub const ALL: [Suspension; 4] = [
        Suspension::Rigid,
        Suspension::Passive,
        Suspension::Active,
        Suspension::Blind,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Suspension::Rigid => "rigid",
            Suspension::Passive => "passive",
            Suspension::Active => "active",
            Suspension::Blind => "blind",
        }
    }

    /// The active and blind suspensions: those with a feedback gain.
    pub fn has_gains(self) -> bool {
        matches!(self, Suspension::Active | Suspension::Blind)
    }
}

impl fmt::Display for Suspension {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Suspension {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Suspension::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| {
                format!("unknown suspension `{s}`: write one of rigid, passive, active, blind")
            })
    }
}

/// The rigid-winglet plant with its control input: x' = A x + B u + d η.
#[derive(Clone, Debug)]
pub struct Plant {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub d: DVector<f64>,
}

/// Winglet springs (ft·lb/rad) and dampers (ft·lb·s/rad) of the passive suspension.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Springs {
    pub k1: f64,
    pub k2: f64,
    pub b1: f64,
    pub b2: f64,
}

impl Springs {
    pub fn of(v: &Vehicle) -> Springs {
        Springs {
            k1: v.passive.k1_ftlb_per_rad,
            k2: v.passive.k2_ftlb_per_rad,
            b1: v.passive.b1_ftlbs_per_rad,
            b2: v.passive.b2_ftlbs_per_rad,
        }
    }
}

/// A suspension's closed system x' = A x + d η, with the winglet deflections as
/// linear functions of the state, u = U x.
#[derive(Clone, Debug)]
pub struct System {
    pub suspension: Suspension,
    pub a: DMatrix<f64>,
    pub d: DVector<f64>,
    /// u = (δw1, δw2) = U x, 2 × n (zero for the rigid vehicle).
    pub controls: DMatrix<f64>,
    pub state_names: Vec<&'static str>,
    /// The feedback gains, for active and blind.
    pub gains: Option<Gains>,
}

impl System {
    pub fn n(&self) -> usize {
        self.a.nrows()
    }

    /// The stationary state covariance under the guideway noise, and its
    /// Lyapunov residual (`numeric::lyapunov::covariance`).
    pub fn covariance(&self) -> Result<(DMatrix<f64>, f64), NumericError> {
        lyapunov::covariance(
            &self.a,
            &DMatrix::from_column_slice(self.n(), 1, self.d.as_slice()),
        )
        .map_err(|e| e.in_unit("1/tau_D"))
    }

    /// Frequency responses to the guideway noise; `tau_d` = τ_D in seconds.
    pub fn frequency_response(&self, tau_d: f64) -> FrequencyResponse {
        FrequencyResponse::new(&self.a, &self.d, tau_d)
    }

    /// The modes, with the heave/pitch ratio h̄_r/θ_r of each oscillatory one.
    pub fn modes(&self, tau_d: f64) -> Result<Vec<Mode>, NumericError> {
        modes::modes(&self.a, tau_d, Some((H_R, TH_R)))
    }

    /// The free response from `x0` over `duration_s` seconds.
    pub fn free_response(
        &self,
        x0: &DVector<f64>,
        tau_d: f64,
        duration_s: f64,
        steps: usize,
    ) -> Result<History, NumericError> {
        transient::free_response(&self.a, x0, tau_d, duration_s, steps)
    }
}

/// The report's initial condition (Figs. 4, 7, 10): θ_r0 = 0.1, h̄_r0' = −1.0
/// (with the guideway at rest h̄_r' = h̄_v', so h̄_v'0 = −1.0).
pub fn report_initial_state(n: usize, theta_r0: f64, h_r_dot0: f64) -> DVector<f64> {
    let mut x = DVector::zeros(n);
    x[TH_R] = theta_r0;
    x[0] = h_r_dot0;
    x
}

/// The plant matrices (report eq. 5 in state form; [`equations::plant`]).
pub fn plant(v: &Vehicle) -> Plant {
    let (a, b, d) = equations::plant(
        &Constants::of(v),
        &quantities(v, &Springs::of(v), &Gains::zeros()),
    );
    Plant {
        a: matrix(&a),
        b: matrix(&b),
        d: DVector::from_vec(d),
    }
}

/// The eight stability derivatives in `Quantities::derivatives` order.
pub fn derivative_values(v: &Vehicle) -> [f64; 8] {
    let d = &v.derivatives;
    [
        d.CL_h,
        d.CL_theta,
        d.CM_h,
        d.CM_theta,
        d.CL_Dh,
        d.CL_Dtheta,
        d.CM_Dh,
        d.CM_Dtheta,
    ]
}

/// The vehicle's values of everything a family may vary.
pub fn quantities(v: &Vehicle, springs: &Springs, gains: &Gains) -> Quantities<f64> {
    let c = &v.control;
    Quantities {
        derivatives: derivative_values(v),
        controls: [c.CL_dw1, c.CL_dw2, c.CM_dw1, c.CM_dw2],
        springs: [springs.k1, springs.k2],
        dampers: [springs.b1, springs.b2],
        hinge_moment: v.passive.hinge_moment_scale_ftlb,
        centre_of_pressure: v.passive.centre_of_pressure,
        gains: [
            std::array::from_fn(|c| gains[(0, c)]),
            std::array::from_fn(|c| gains[(1, c)]),
        ],
    }
}

fn matrix(rows: &[Vec<f64>]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), rows[0].len(), |r, c| rows[r][c])
}

/// One suspension's system from its [`equations`].
pub fn system(v: &Vehicle, suspension: Suspension, springs: &Springs, gains: &Gains) -> System {
    let e = equations::equations(
        suspension,
        &Constants::of(v),
        &quantities(v, springs, gains),
    );
    let state_names = if suspension == Suspension::Passive {
        PASSIVE_STATES.to_vec()
    } else {
        RIGID_STATES.to_vec()
    };
    let gains = match suspension {
        Suspension::Active => Some(*gains),
        Suspension::Blind => Some(blind_gains(gains)),
        _ => None,
    };
    System {
        suspension,
        a: matrix(&e.a),
        d: DVector::from_vec(e.d),
        controls: matrix(&e.controls),
        state_names,
        gains,
    }
}

/// The rigid vehicle (winglets fixed): 6 states.
pub fn rigid(v: &Vehicle) -> System {
    system(v, Suspension::Rigid, &Springs::of(v), &Gains::zeros())
}

/// Active suspension with full state feedback u = G x: A + B G (report eq. 35
/// with G = −Kᵀ).
pub fn active(v: &Vehicle, gains: &Gains) -> System {
    system(v, Suspension::Active, &Springs::of(v), gains)
}

/// Partially blind active suspension: only G's columns on h̄_r and θ_r.
pub fn blind(v: &Vehicle, gains: &Gains) -> System {
    system(v, Suspension::Blind, &Springs::of(v), gains)
}

/// G with every column but h̄_r and θ_r set to zero.
pub fn blind_gains(gains: &Gains) -> Gains {
    let mut g = Gains::zeros();
    for c in [H_R, TH_R] {
        g.set_column(c, &gains.column(c));
    }
    g
}

/// Passive suspension (report eq. 19–20): the winglet deflections are states,
///
/// ```text
///   b1 δw1' = h_m ȳ_cp ΔC_L − K1 δw1,    b2 δw2' = h_m k̄_y² ΔC_M − K2 δw2,   b = B/τ_D
/// ```
///
/// where ΔC_L, ΔC_M are the right-hand sides of rows 1–2 (damping, stiffness and
/// control terms).
pub fn passive(v: &Vehicle, springs: &Springs) -> System {
    system(v, Suspension::Passive, springs, &Gains::zeros())
}

/// What an output measures.
#[derive(Clone, Debug, PartialEq)]
pub enum Quantity {
    /// Seat vertical acceleration at a station (x in chords from the nose), g.
    Accel(Station),
    /// Gap variation at the leading edge, inches.
    GapLe,
    /// Gap variation at the trailing edge, inches.
    GapTe,
    /// Winglet deflection about the longitudinal axis, rad.
    Dw1,
    /// Winglet deflection about the lateral axis, rad.
    Dw2,
}

/// One output y = scale · (row · x), in the unit named.
#[derive(Clone, Debug)]
pub struct Output {
    pub quantity: Quantity,
    /// Name as used in tables and files (`accel_g_cg`, `gap_in_le`, `dw_rad_dw1`).
    pub name: String,
    pub unit: &'static str,
    /// Nondimensional output row on the state.
    pub row: DVector<f64>,
    /// Factor from the nondimensional output to `unit`.
    pub scale: f64,
}

impl Output {
    /// rms in the output's unit under state covariance `cov`.
    pub fn rms(&self, cov: &DMatrix<f64>) -> f64 {
        self.scale * output_rms(cov, &self.row)
    }

    /// One-sided PSD at f Hz, in the output's unit²/Hz.
    pub fn psd(&self, fr: &FrequencyResponse, f_hz: f64) -> f64 {
        fr.psd(&self.row, self.scale, f_hz)
    }

    /// ∫ PSD df over [f_lo, f_hi] (f_hi may be infinite), relative tolerance `tol`.
    pub fn mean_square(
        &self,
        fr: &FrequencyResponse,
        f_lo: f64,
        f_hi: f64,
        tol: f64,
    ) -> Result<f64, NumericError> {
        fr.mean_square(&self.row, self.scale, f_lo, f_hi, tol)
    }
}

/// Output rows (Table D-IV as reconstructed): seat acceleration
/// h̄_v'' − (x̄ − x̄_cg) θ_v'' (÷ C_L0 for g), gaps
/// 0.707(h̄_r + (W_w/c) δw1) + x̄_cg (θ_r + δw2) and
/// 0.707(h̄_r + (W_w/c) δw1) − (1 − x̄_cg)(θ_r + δw2) (× c × 12 for inches), and the
/// two winglet deflections (rad; omitted for the rigid vehicle).
pub fn outputs(v: &Vehicle, sys: &System, stations: &[Station]) -> Vec<Output> {
    let n = sys.n();
    let e = Equations {
        a: (0..n)
            .map(|r| sys.a.row(r).iter().copied().collect())
            .collect(),
        d: sys.d.iter().copied().collect(),
        controls: (0..2)
            .map(|r| sys.controls.row(r).iter().copied().collect())
            .collect(),
    };
    let xs: Vec<f64> = stations.iter().map(|s| s.x).collect();
    let mut rows = equations::output_rows(&Constants::of(v), &e, &xs).into_iter();
    let mut row = || DVector::from_vec(rows.next().expect("one row per output"));
    let mut out = Vec::new();
    for st in stations {
        out.push(Output {
            quantity: Quantity::Accel(st.clone()),
            name: format!("accel_g_{}", st.name),
            unit: "g",
            row: row(),
            scale: 1.0 / v.flight.lift_coefficient,
        });
    }
    let inches = v.geometry.chord_ft * 12.0;
    out.push(Output {
        quantity: Quantity::GapLe,
        name: "gap_in_le".into(),
        unit: "in",
        row: row(),
        scale: inches,
    });
    out.push(Output {
        quantity: Quantity::GapTe,
        name: "gap_in_te".into(),
        unit: "in",
        row: row(),
        scale: inches,
    });
    if sys.suspension != Suspension::Rigid {
        for (r, (quantity, name)) in [(Quantity::Dw1, "dw_rad_dw1"), (Quantity::Dw2, "dw_rad_dw2")]
            .into_iter()
            .enumerate()
        {
            out.push(Output {
                quantity,
                name: name.into(),
                unit: "rad",
                row: sys.controls.row(r).transpose(),
                scale: 1.0,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_rows_follow_the_equations() {
        let v = Vehicle::tracv_1977();
        let s = rigid(&v);
        let r = v.sqrt_2mu();
        // Row 1: h̄_v'' = (C_L_Dh/(2μ)^½)(h̄_v' − (2μ)^½ θ_ga) + ... + C_L_h h̄_r + C_L_θ θ_r
        assert!((s.a[(0, 0)] - v.derivatives.CL_Dh / r).abs() < 1e-12);
        assert!((s.a[(0, 5)] + v.derivatives.CL_Dh).abs() < 1e-12);
        assert_eq!(s.a[(0, 2)], v.derivatives.CL_h);
        assert_eq!(s.a[(2, 5)], -r);
        assert!(s.d[4] > 0.0 && s.d.iter().filter(|&&x| x != 0.0).count() == 1);
    }

    #[test]
    fn blind_keeps_only_position_feedback() {
        let g = Gains::from_fn(|r, c| (r * 6 + c + 1) as f64);
        let b = blind_gains(&g);
        for c in 0..6 {
            let kept = c == H_R || c == TH_R;
            assert_eq!(b[(0, c)] != 0.0, kept);
            assert_eq!(b[(1, c)] != 0.0, kept);
        }
    }

    #[test]
    fn passive_hull_rows_are_the_rigid_rows_plus_winglet_columns() {
        // The hull rows of the passive system are the rigid rows, plus F on the δw states.
        let v = Vehicle::tracv_1977();
        let sp = passive(&v, &Springs::of(&v));
        let r = rigid(&v);
        assert_eq!(sp.a.view((0, 0), (6, 6)), r.a);
        assert!((sp.a[(6, 6)] < 0.0) && (sp.a[(7, 7)] < 0.0));
    }

    #[test]
    fn suspension_names_round_trip() {
        for s in Suspension::ALL {
            assert_eq!(s.name().parse::<Suspension>().unwrap(), s);
        }
        assert!("hover".parse::<Suspension>().unwrap_err().contains("rigid"));
    }
}
