//! The TRACV's state equations written once, generic over the scalar: f64 for
//! the analyses and the sweeps' direct assembly (through [`crate::vehicle::statespace`]),
//! [`Symbolic`](crate::numeric::polynomial::Symbolic) for the exact
//! multi-affine form that `certify` proves things about and the kernels
//! evaluate. One writing means the form is the expansion of the very
//! arithmetic the f64 path does (RECONSTRUCTION.md, report eq. 5, 19–20, 35,
//! D-1), in the same order of operations.
use crate::numeric::polynomial::Ring;
use crate::vehicle::file::Vehicle;
use crate::vehicle::guideway::GuidewayFilter;
use crate::vehicle::statespace::{Suspension, H_R, TH_R};

/// What a family may vary, in the scalar `T`.
#[derive(Clone, Debug)]
pub struct Quantities<T> {
    /// C_L_h, C_L_θ, C_M_h, C_M_θ, C_L_Dh, C_L_Dθ, C_M_Dh, C_M_Dθ.
    pub derivatives: [T; 8],
    /// C_L_δw1, C_L_δw2, C_M_δw1, C_M_δw2.
    pub controls: [T; 4],
    /// K1, K2 (ft·lb/rad).
    pub springs: [T; 2],
    /// B1, B2 (ft·lb·s/rad).
    pub dampers: [T; 2],
    /// h_m (ft·lb).
    pub hinge_moment: T,
    /// ȳ_cp.
    pub centre_of_pressure: T,
    /// u = G x, rows δw1, δw2, columns the rigid states.
    pub gains: [[T; 6]; 2],
}

/// The numbers no family varies.
#[derive(Clone, Copy, Debug)]
pub struct Constants {
    pub sqrt_2mu: f64,
    pub guideway: GuidewayFilter,
    pub tau_d: f64,
    pub radius_of_gyration: f64,
    pub x_cg: f64,
    pub span_over_chord: f64,
}

impl Constants {
    pub fn of(v: &Vehicle) -> Constants {
        Constants {
            sqrt_2mu: v.sqrt_2mu(),
            guideway: GuidewayFilter::of(v),
            tau_d: v.flight.tau_dynamic_s,
            radius_of_gyration: v.geometry.radius_of_gyration,
            x_cg: v.geometry.x_cg,
            span_over_chord: v.geometry.winglet_span_ft / v.geometry.chord_ft,
        }
    }
}

/// A suspension's equations x' = A x + d η, u = U x, rows as vectors.
#[derive(Clone, Debug)]
pub struct Equations<T> {
    pub a: Vec<Vec<T>>,
    pub d: Vec<T>,
    /// U, 2 × n.
    pub controls: Vec<Vec<T>>,
}

fn zeros<T: Ring>(rows: usize, cols: usize) -> Vec<Vec<T>> {
    vec![vec![T::from(0.0); cols]; rows]
}

/// The plant x' = A x + B u + d η (report eq. 5 in state form): rows 1–2
/// x_v'' = −C (x_v' − x_g') − K x_r + F u, rows 3–4 x_r' = x_v' − x_g', rows
/// 5–6 the guideway filter.
pub fn plant<T: Ring>(c: &Constants, q: &Quantities<T>) -> (Vec<Vec<T>>, Vec<Vec<T>>, Vec<T>) {
    let s = c.sqrt_2mu;
    let dv = &q.derivatives;
    let sc = || T::from(s);
    // −C = (2μ)^-½ [[C_L_Dh, C_L_Dθ], [C_M_Dh, C_M_Dθ]], −K = [[C_L_h, C_L_θ], [C_M_h, C_M_θ]].
    let minus_c = [
        [dv[4].clone() / sc(), dv[5].clone() / sc()],
        [dv[6].clone() / sc(), dv[7].clone() / sc()],
    ];
    let minus_k = [[&dv[0], &dv[1]], [&dv[2], &dv[3]]];
    let f = [
        [&q.controls[0], &q.controls[1]],
        [&q.controls[2], &q.controls[3]],
    ];
    let g = c.guideway;
    let mut a = zeros::<T>(6, 6);
    for r in 0..2 {
        // −C x_r' with x_r' = (h̄_v' − (2μ)^½ θ_ga, θ_v' − θ_ga')
        a[r][0] = minus_c[r][0].clone();
        a[r][1] = minus_c[r][1].clone();
        a[r][5] = -minus_c[r][0].clone() * sc();
        a[r][4] = -minus_c[r][1].clone();
        // −K x_r
        a[r][2] = minus_k[r][0].clone();
        a[r][3] = minus_k[r][1].clone();
    }
    a[2][0] = T::from(1.0);
    a[2][5] = T::from(-s);
    a[3][1] = T::from(1.0);
    a[3][4] = T::from(-1.0);
    a[4][4] = T::from(-g.c1);
    a[4][5] = T::from(-g.c0);
    a[5][4] = T::from(1.0);
    let mut b = zeros::<T>(6, 2);
    for r in 0..2 {
        b[r][0] = f[r][0].clone();
        b[r][1] = f[r][1].clone();
    }
    let mut d = vec![T::from(0.0); 6];
    d[4] = T::from(g.gain);
    (a, b, d)
}

/// The equations of one suspension: rigid (6 states), passive (8: report eq.
/// 19–20, b_w δw' = h_m ȳ_w ΔC − K_w δw with b = B/τ_D), active (A + B G) or
/// blind (G's columns on h̄_r and θ_r only).
pub fn equations<T: Ring>(
    suspension: Suspension,
    c: &Constants,
    q: &Quantities<T>,
) -> Equations<T> {
    let (pa, pb, pd) = plant(c, q);
    match suspension {
        Suspension::Rigid => Equations {
            a: pa,
            d: pd,
            controls: zeros(2, 6),
        },
        Suspension::Active | Suspension::Blind => {
            let mut g = q.gains.clone();
            if suspension == Suspension::Blind {
                for row in g.iter_mut() {
                    for (col, x) in row.iter_mut().enumerate() {
                        if col != H_R && col != TH_R {
                            *x = T::from(0.0);
                        }
                    }
                }
            }
            let mut a = pa;
            for (r, row) in a.iter_mut().enumerate() {
                for (col, x) in row.iter_mut().enumerate() {
                    let bg =
                        pb[r][0].clone() * g[0][col].clone() + pb[r][1].clone() * g[1][col].clone();
                    *x = x.clone() + bg;
                }
            }
            Equations {
                a,
                d: pd,
                controls: g.iter().map(|r| r.to_vec()).collect(),
            }
        }
        Suspension::Passive => passive(c, q, pa, pb, pd),
    }
}

fn passive<T: Ring>(
    c: &Constants,
    q: &Quantities<T>,
    pa: Vec<Vec<T>>,
    pb: Vec<Vec<T>>,
    pd: Vec<T>,
) -> Equations<T> {
    let mut a = zeros::<T>(8, 8);
    for r in 0..6 {
        a[r][..6].clone_from_slice(&pa[r]);
        a[r][6..].clone_from_slice(&pb[r]);
    }
    let hm = &q.hinge_moment;
    let arm = [
        hm.clone() * q.centre_of_pressure.clone(),
        hm.clone() * T::from(c.radius_of_gyration.powi(2)),
    ];
    for w in 0..2 {
        let b = q.dampers[w].clone() / T::from(c.tau_d);
        let mut row: Vec<T> = a[w].iter().map(|x| x.clone() * arm[w].clone()).collect();
        row[6 + w] = row[6 + w].clone() - q.springs[w].clone();
        a[6 + w] = row.into_iter().map(|x| x / b.clone()).collect();
    }
    let mut d = vec![T::from(0.0); 8];
    d[4] = pd[4].clone();
    let mut controls = zeros::<T>(2, 8);
    controls[0][6] = T::from(1.0);
    controls[1][7] = T::from(1.0);
    Equations { a, d, controls }
}

/// The output rows on the state (report Table D-IV as reconstructed),
/// nondimensional: the seat acceleration at each station x (chords from the
/// nose) h̄_v'' − (x − x̄_cg) θ_v'', then the gaps at the leading and trailing
/// edge 0.707(h̄_r + (W_w/c) δw1) + x̄_cg (θ_r + δw2) and
/// 0.707(h̄_r + (W_w/c) δw1) − (1 − x̄_cg)(θ_r + δw2). The winglet
/// deflections are the rows of U.
pub fn output_rows<T: Ring>(c: &Constants, e: &Equations<T>, stations: &[f64]) -> Vec<Vec<T>> {
    let n = e.a.len();
    let mut out = Vec::new();
    for &x in stations {
        let arm = T::from(x - c.x_cg);
        out.push(
            (0..n)
                .map(|j| e.a[0][j].clone() - e.a[1][j].clone() * arm.clone())
                .collect(),
        );
    }
    let unit = |i: usize, j: usize| T::from(if i == j { 1.0 } else { 0.0 });
    let heave: Vec<T> = (0..n)
        .map(|j| {
            (unit(j, H_R) + e.controls[0][j].clone() * T::from(c.span_over_chord)) * T::from(0.707)
        })
        .collect();
    let pitch: Vec<T> = (0..n)
        .map(|j| unit(j, TH_R) + e.controls[1][j].clone())
        .collect();
    let xcg = c.x_cg;
    out.push(
        (0..n)
            .map(|j| heave[j].clone() + pitch[j].clone() * T::from(xcg))
            .collect(),
    );
    out.push(
        (0..n)
            .map(|j| heave[j].clone() - pitch[j].clone() * T::from(1.0 - xcg))
            .collect(),
    );
    out
}
