//! The built-in TRACV as a family source: a vehicle, a suspension and its base
//! design, and the swept parameters by name (`derivatives.CL_h`,
//! `passive.B1_ftlbs_per_rad`, `gain.dw1.h_r`, `path.th_r`). [`TracvFamily::assemble`]
//! builds the stacked system S(p) = [A; C] (C: seat accelerations at the chosen
//! stations, then the two gaps) directly from the model at any parameter vector.
use crate::design::lqr;
use crate::family::FamilyError;
use crate::numeric::polynomial::Symbolic;
use crate::vehicle::equations::{self, Constants, Quantities};
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{
    self, derivative_values, outputs, Gains, Quantity, Springs, Suspension, System, RIGID_STATES,
};

/// What a named parameter changes.
#[derive(Clone, Debug, PartialEq)]
pub enum Param {
    /// A stability derivative, by index in [`DERIVATIVES`].
    Derivative(usize),
    /// A control derivative, by index in [`CONTROL_DERIVATIVES`].
    Control(usize),
    /// A passive spring (0: K1, 1: K2), ft·lb/rad.
    Spring(usize),
    /// A passive damper (0: B1, 1: B2), ft·lb·s/rad; enters as 1/B.
    Damper(usize),
    /// The hinge moment scale h_m (ft·lb).
    HingeMoment,
    /// The centre of pressure ȳ_cp.
    CentreOfPressure,
    /// One gain entry (control row, state column).
    Gain(usize, usize),
    /// A scale factor on both controls' gains on one state (nominal 1).
    Path(usize),
}

pub const DERIVATIVES: [&str; 8] = [
    "CL_h",
    "CL_theta",
    "CM_h",
    "CM_theta",
    "CL_Dh",
    "CL_Dtheta",
    "CM_Dh",
    "CM_Dtheta",
];
pub const CONTROL_DERIVATIVES: [&str; 4] = ["CL_dw1", "CL_dw2", "CM_dw1", "CM_dw2"];
const PASSIVE_KEYS: [&str; 6] = [
    "K1_ftlb_per_rad",
    "K2_ftlb_per_rad",
    "B1_ftlbs_per_rad",
    "B2_ftlbs_per_rad",
    "hinge_moment_scale_ftlb",
    "centre_of_pressure",
];

/// Every parameter name a sweep may use (for messages and docs).
pub fn parameter_names() -> Vec<String> {
    let mut v: Vec<String> = DERIVATIVES
        .iter()
        .map(|d| format!("derivatives.{d}"))
        .collect();
    v.extend(
        CONTROL_DERIVATIVES
            .iter()
            .map(|d| format!("control_derivatives.{d}")),
    );
    v.extend(PASSIVE_KEYS.iter().map(|d| format!("passive.{d}")));
    for c in ["dw1", "dw2"] {
        v.extend(RIGID_STATES.iter().map(|s| format!("gain.{c}.{s}")));
    }
    v.extend(RIGID_STATES.iter().map(|s| format!("path.{s}")));
    v
}

/// Unit of a TRACV parameter's value, for tables and axis labels:
/// stability and control derivatives and gains are nondimensional (report
/// eq. 5, u = G x on nondimensional states), a path is a scale factor, the
/// passive constants carry their units.
pub fn parameter_unit(name: &str) -> &'static str {
    match name.split_once('.') {
        Some(("path", _)) => "x nominal",
        Some(("passive", k)) if k.starts_with('K') => "ft·lb/rad",
        Some(("passive", k)) if k.starts_with('B') => "ft·lb·s/rad",
        Some(("passive", "hinge_moment_scale_ftlb")) => "ft·lb",
        _ => "nondim",
    }
}

impl Param {
    /// Parse a parameter name as written in sweep files.
    pub fn parse(name: &str) -> Result<Param, FamilyError> {
        let unknown = |hint: String| FamilyError::UnknownParameter {
            name: name.to_string(),
            hint,
        };
        let (table, key) = name.split_once('.').ok_or_else(|| {
            unknown("write table.key, e.g. derivatives.CL_h, gain.dw1.h_r or path.h_r".into())
        })?;
        let find = |list: &[&str], key: &str| list.iter().position(|k| *k == key);
        let p = match table {
            "derivatives" => find(&DERIVATIVES, key).map(Param::Derivative),
            "control_derivatives" => find(&CONTROL_DERIVATIVES, key).map(Param::Control),
            "passive" => find(&PASSIVE_KEYS, key).map(|i| match i {
                0 | 1 => Param::Spring(i),
                2 | 3 => Param::Damper(i - 2),
                4 => Param::HingeMoment,
                _ => Param::CentreOfPressure,
            }),
            "gain" => key.split_once('.').and_then(|(c, s)| {
                let row = find(&["dw1", "dw2"], c)?;
                Some(Param::Gain(row, find(&RIGID_STATES, s)?))
            }),
            "path" => find(&RIGID_STATES, key).map(Param::Path),
            _ => None,
        };
        p.ok_or_else(|| {
            unknown(format!(
                "the parameters are: {}",
                parameter_names().join(", ")
            ))
        })
    }

    /// True for a scale-factor parameter (its value is a factor, not a quantity).
    pub fn is_scale(&self) -> bool {
        matches!(self, Param::Path(_))
    }
}

/// A vehicle, a suspension with its base design, swept parameters and outputs.
#[derive(Clone, Debug)]
pub struct TracvFamily {
    pub vehicle: Vehicle,
    pub suspension: Suspension,
    pub springs: Springs,
    pub gains: Gains,
    pub params: Vec<Param>,
    /// Seat stations of the acceleration outputs (outputs 0..stations.len()).
    pub stations: Vec<Station>,
}

impl TracvFamily {
    /// Build a family. `gains`/`springs` default to the vehicle's design.
    pub fn new(
        vehicle: Vehicle,
        suspension: Suspension,
        names: &[String],
        stations: Vec<Station>,
        gains: Option<Gains>,
        springs: Option<Springs>,
    ) -> Result<TracvFamily, FamilyError> {
        let mut params = Vec::new();
        for n in names {
            let p = Param::parse(n)?;
            let feedback = suspension.has_gains();
            let why = match &p {
                Param::Gain(..) | Param::Path(_) if !feedback => {
                    Some("only active and blind suspensions have gains")
                }
                Param::Spring(_)
                | Param::Damper(_)
                | Param::HingeMoment
                | Param::CentreOfPressure
                    if suspension != Suspension::Passive =>
                {
                    Some("only the passive suspension has winglet springs and dampers")
                }
                Param::Control(_) if suspension == Suspension::Rigid => {
                    Some("the rigid vehicle has no controls")
                }
                _ => None,
            };
            if let Some(why) = why {
                return Err(FamilyError::NotApplicable {
                    name: n.clone(),
                    suspension,
                    why: why.into(),
                });
            }
            params.push(p);
        }
        let gains = match gains {
            Some(g) => g,
            None if suspension.has_gains() => lqr::vehicle_gains(&vehicle)?,
            None => Gains::zeros(),
        };
        let springs = springs.unwrap_or_else(|| Springs::of(&vehicle));
        Ok(TracvFamily {
            vehicle,
            suspension,
            springs,
            gains,
            params,
            stations,
        })
    }

    /// Nominal value of each swept parameter.
    pub fn nominal(&self) -> Vec<f64> {
        let v = &self.vehicle;
        self.params
            .iter()
            .map(|p| match *p {
                Param::Derivative(i) => derivative_values(v)[i],
                Param::Control(i) => controls(v)[i],
                Param::Spring(0) => self.springs.k1,
                Param::Spring(_) => self.springs.k2,
                Param::Damper(0) => self.springs.b1,
                Param::Damper(_) => self.springs.b2,
                Param::HingeMoment => v.passive.hinge_moment_scale_ftlb,
                Param::CentreOfPressure => v.passive.centre_of_pressure,
                Param::Gain(r, c) => self.gains[(r, c)],
                Param::Path(_) => 1.0,
            })
            .collect()
    }

    /// The vehicle at parameter vector `p`: its derivatives, control
    /// derivatives, hinge moment and centre of pressure (springs, dampers,
    /// gains and paths are the design's, applied by [`TracvFamily::system`]).
    pub fn vehicle_at(&self, p: &[f64]) -> Vehicle {
        let mut v = self.vehicle.clone();
        let mut d = derivative_values(&v);
        let mut c = controls(&v);
        for (param, &x) in self.params.iter().zip(p) {
            match *param {
                Param::Derivative(i) => d[i] = x,
                Param::Control(i) => c[i] = x,
                Param::HingeMoment => v.passive.hinge_moment_scale_ftlb = x,
                Param::CentreOfPressure => v.passive.centre_of_pressure = x,
                _ => {}
            }
        }
        set_derivatives(&mut v, &d, &c);
        v
    }

    /// The system at parameter vector `p` (direct model assembly).
    pub fn system(&self, p: &[f64]) -> System {
        let v = self.vehicle_at(p);
        let mut springs = self.springs;
        let mut gains = self.gains;
        let mut path = [1.0; 6];
        for (param, &x) in self.params.iter().zip(p) {
            match *param {
                Param::Spring(0) => springs.k1 = x,
                Param::Spring(_) => springs.k2 = x,
                Param::Damper(0) => springs.b1 = x,
                Param::Damper(_) => springs.b2 = x,
                Param::Gain(r, col) => gains[(r, col)] = x,
                Param::Path(col) => path[col] = x,
                _ => {}
            }
        }
        for (col, s) in path.iter().enumerate() {
            for r in 0..2 {
                gains[(r, col)] *= s;
            }
        }
        match self.suspension {
            Suspension::Rigid => statespace::rigid(&v),
            Suspension::Passive => statespace::passive(&v, &springs),
            Suspension::Active => statespace::active(&v, &gains),
            Suspension::Blind => statespace::blind(&v, &gains),
        }
    }

    /// Output names in order: `accel_g_<station>`..., `gap_in_le`, `gap_in_te`.
    pub fn output_names(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .stations
            .iter()
            .map(|s| format!("accel_g_{}", s.name))
            .collect();
        v.push("gap_in_le".into());
        v.push("gap_in_te".into());
        v
    }

    /// Unit factor of each output (nondimensional → g or inches).
    pub fn output_scales(&self) -> Vec<f64> {
        let sys = self.system(&self.nominal());
        self.selected_outputs(&sys)
            .iter()
            .map(|o| o.scale)
            .collect()
    }

    fn selected_outputs(&self, sys: &System) -> Vec<statespace::Output> {
        outputs(&self.vehicle, sys, &self.stations)
            .into_iter()
            .filter(|o| {
                matches!(
                    o.quantity,
                    Quantity::Accel(_) | Quantity::GapLe | Quantity::GapTe
                )
            })
            .collect()
    }

    /// S(p) = [A; C] row-major and the noise column d.
    pub fn assemble(&self, p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let sys = self.system(p);
        let n = sys.n();
        let outs = self.selected_outputs(&sys);
        let mut s = Vec::with_capacity((n + outs.len()) * n);
        for r in 0..n {
            s.extend((0..n).map(|c| sys.a[(r, c)]));
        }
        for o in &outs {
            s.extend(o.row.iter().copied());
        }
        (s, sys.d.iter().copied().collect())
    }
}

impl TracvFamily {
    /// S(p) = [A; C] (row-major) and the noise column evaluated exactly
    /// (`numeric::polynomial`) by the same [`equations`] the f64 assembly
    /// runs: the swept parameters are the variables.
    pub fn symbolic(&self) -> (Vec<Symbolic>, Vec<Symbolic>) {
        let nv = self.params.len();
        let base = statespace::quantities(&self.vehicle, &self.springs, &self.gains);
        let c = Symbolic::Const;
        let mut q = Quantities {
            derivatives: base.derivatives.map(c),
            controls: base.controls.map(c),
            springs: base.springs.map(c),
            dampers: base.dampers.map(c),
            hinge_moment: c(base.hinge_moment),
            centre_of_pressure: c(base.centre_of_pressure),
            gains: base.gains.map(|r| r.map(c)),
        };
        let mut path: [Symbolic; 6] = std::array::from_fn(|_| c(1.0));
        for (k, param) in self.params.iter().enumerate() {
            let x = Symbolic::variable(nv, k);
            match *param {
                Param::Derivative(i) => q.derivatives[i] = x,
                Param::Control(i) => q.controls[i] = x,
                Param::Spring(i) => q.springs[i] = x,
                Param::Damper(i) => q.dampers[i] = x,
                Param::HingeMoment => q.hinge_moment = x,
                Param::CentreOfPressure => q.centre_of_pressure = x,
                Param::Gain(r, col) => q.gains[r][col] = x,
                Param::Path(col) => path[col] = x,
            }
        }
        // As `system`: every gain column times its path factor (1 unless swept).
        for row in q.gains.iter_mut() {
            for (g, s) in row.iter_mut().zip(&path) {
                *g = g.clone() * s.clone();
            }
        }
        let constants = Constants::of(&self.vehicle);
        let e = equations::equations(self.suspension, &constants, &q);
        let xs: Vec<f64> = self.stations.iter().map(|s| s.x).collect();
        let mut s: Vec<Symbolic> = e.a.iter().flatten().cloned().collect();
        s.extend(
            equations::output_rows(&constants, &e, &xs)
                .into_iter()
                .flatten(),
        );
        (s, e.d)
    }
}

fn controls(v: &Vehicle) -> [f64; 4] {
    let c = &v.control;
    [c.CL_dw1, c.CL_dw2, c.CM_dw1, c.CM_dw2]
}

fn set_derivatives(v: &mut Vehicle, d: &[f64; 8], c: &[f64; 4]) {
    let x = &mut v.derivatives;
    [
        x.CL_h,
        x.CL_theta,
        x.CM_h,
        x.CM_theta,
        x.CL_Dh,
        x.CL_Dtheta,
        x.CM_Dh,
        x.CM_Dtheta,
    ] = *d;
    let y = &mut v.control;
    [y.CL_dw1, y.CL_dw2, y.CM_dw1, y.CM_dw2] = *c;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::family::parametric::VarMap;
    use crate::family::Family;

    fn stations(v: &Vehicle) -> Vec<Station> {
        v.stations.clone()
    }

    #[test]
    fn expansion_matches_assembly_for_each_suspension() {
        let v = Vehicle::tracv_1977();
        let cases: [(Suspension, &[&str]); 3] = [
            (
                Suspension::Active,
                &[
                    "path.h_r",
                    "path.th_r",
                    "derivatives.CL_h",
                    "control_derivatives.CL_dw1",
                    "gain.dw2.th_ga",
                ],
            ),
            (
                Suspension::Passive,
                &[
                    "passive.K1_ftlb_per_rad",
                    "passive.B1_ftlbs_per_rad",
                    "derivatives.CM_theta",
                    "passive.B2_ftlbs_per_rad",
                ],
            ),
            (
                Suspension::Rigid,
                &["derivatives.CL_h", "derivatives.CM_Dtheta"],
            ),
        ];
        for (s, names) in cases {
            let names: Vec<String> = names.iter().map(|x| x.to_string()).collect();
            let f = Family::new(v.clone(), s, &names, stations(&v), None, None).unwrap();
            let sys = f.parametric().unwrap();
            // An independent point, far from nominal.
            let p: Vec<f64> = f.nominal().iter().map(|x| x * 1.37).collect();
            let (want, _) = f.assemble(&p);
            let mut got = vec![0.0; want.len()];
            sys.evaluate(&p, &mut got);
            for (a, b) in want.iter().zip(&got) {
                assert!((a - b).abs() <= 1e-9 * (1.0 + a.abs()), "{s}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn triple_products_are_represented_exactly() {
        // h_m · ȳ_cp · (1/B1) appears in the winglet row: degree three, and
        // multi-affine in (h_m, ȳ_cp, 1/B1). The exact form keeps the
        // monomial (a pair expansion would drop it).
        let v = Vehicle::tracv_1977();
        let names: Vec<String> = [
            "passive.hinge_moment_scale_ftlb",
            "passive.centre_of_pressure",
            "passive.B1_ftlbs_per_rad",
        ]
        .iter()
        .map(|x| x.to_string())
        .collect();
        let f = Family::new(
            v.clone(),
            Suspension::Passive,
            &names,
            stations(&v),
            None,
            None,
        )
        .unwrap();
        let sys = f.parametric().unwrap();
        assert!(sys.programs.is_empty());
        assert!(sys.terms.iter().any(|t| t.degree() == 3));
        assert_eq!(
            sys.vars.iter().map(|v| v.0).collect::<Vec<_>>(),
            [VarMap::Identity, VarMap::Identity, VarMap::Reciprocal]
        );
        let p: Vec<f64> = f.nominal().iter().map(|x| x * 2.9).collect();
        let (want, _) = f.assemble(&p);
        let mut got = vec![0.0; want.len()];
        sys.evaluate(&p, &mut got);
        for (a, b) in want.iter().zip(&got) {
            assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn bad_names_say_what_to_write() {
        let e = Param::parse("derivatives.CL_q").unwrap_err().to_string();
        assert!(e.contains("derivatives.CL_h"), "{e}");
        let v = Vehicle::tracv_1977();
        let e = Family::new(
            v.clone(),
            Suspension::Rigid,
            &["path.h_r".into()],
            stations(&v),
            None,
            None,
        )
        .unwrap_err();
        assert!(e.to_string().contains("only active and blind"), "{e}");
    }
}
