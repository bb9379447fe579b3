//! The vehicle file: a raw serde image of the TOML (`deny_unknown_fields`, spans
//! kept for line numbers) and the validated [`Vehicle`] the rest of the program
//! uses. The report's TRACV (`tracv-1977.toml`) is built in as the default.
//!
//! Units follow the file: dimensional inputs in ft, s, lb, slug, rad; stability
//! and control derivatives are nondimensional (heights over chord, dynamic time
//! t/τ_D), exactly as in `RECONSTRUCTION.md`.
use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

/// The built-in vehicle: the TRACV of the 1977 Princeton study, as reconstructed.
pub const BUILTIN_TRACV_1977: &str = include_str!("tracv-1977.toml");

/// Why a vehicle file was refused. Every variant names what to fix.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    #[error("cannot read vehicle file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}, line {line}: `{key}` = {value} is not allowed: {rule}")]
    Value {
        origin: String,
        line: usize,
        key: String,
        value: String,
        rule: String,
    },
}

type Num = Spanned<f64>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    name: Option<String>,
    geometry: RawGeometry,
    flight: RawFlight,
    derivatives: RawDerivatives,
    control_derivatives: RawControl,
    guideway: RawGuideway,
    passive: RawPassive,
    active: RawActive,
    stations: BTreeMap<String, Num>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGeometry {
    chord_ft: Num,
    width_ft: Num,
    winglet_span_ft: Num,
    winglet_gap_ft: Num,
    trailing_edge_height_ft: Num,
    x_cg: Num,
    radius_of_gyration: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFlight {
    speed_fps: Num,
    air_density: Num,
    alpha0_rad: Num,
    weight_lb: Num,
    pitch_inertia_slugft2: Num,
    lift_coefficient: Num,
    relative_density: Num,
    tau_dynamic_s: Num,
    tau_aero_s: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawDerivatives {
    CL_h: Num,
    CL_theta: Num,
    CM_h: Num,
    CM_theta: Num,
    CL_Dh: Num,
    CL_Dtheta: Num,
    CM_Dh: Num,
    CM_Dtheta: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawControl {
    CL_dw1: Num,
    CL_dw2: Num,
    CM_dw1: Num,
    CM_dw2: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGuideway {
    roughness_ft: Num,
    filter_time_constants: Spanned<[f64; 2]>,
    rms_scale: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawPassive {
    hinge_moment_scale_ftlb: Num,
    centre_of_pressure: Num,
    K1_ftlb_per_rad: Num,
    K2_ftlb_per_rad: Num,
    B1_ftlbs_per_rad: Num,
    B2_ftlbs_per_rad: Num,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActive {
    weights: RawWeights,
    /// Optional explicit gains (2 rows: δw1, δw2; 6 columns on the states
    /// h̄_v', θ_v', h̄_r, θ_r, θ_ga', θ_ga). Without them the LQR designs them.
    gains: Option<Spanned<[[f64; 6]; 2]>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWeights {
    heave_accel: Num,
    pitch_accel: Num,
    gap_le: Num,
    gap_te: Num,
    dw1: Num,
    dw2: Num,
}

/// Vehicle geometry (ft unless stated).
#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    pub chord_ft: f64,
    pub width_ft: f64,
    pub winglet_span_ft: f64,
    pub winglet_gap_ft: f64,
    pub trailing_edge_height_ft: f64,
    /// Centre of gravity from the nose, in chords.
    pub x_cg: f64,
    /// Pitch radius of gyration k_y/c.
    pub radius_of_gyration: f64,
}

/// Trim flight condition.
#[derive(Clone, Debug, PartialEq)]
pub struct Flight {
    pub speed_fps: f64,
    pub air_density: f64,
    pub alpha0_rad: f64,
    pub weight_lb: f64,
    pub pitch_inertia_slugft2: f64,
    /// Trim lift coefficient C_L0; a dimensionless heave acceleration h̄'' is C_L0·ḧ/g.
    pub lift_coefficient: f64,
    /// Relative density μ; τ_D/τ_A = (2μ)^½.
    pub relative_density: f64,
    pub tau_dynamic_s: f64,
    pub tau_aero_s: f64,
}

/// Nondimensional stability derivatives (report Table D-III, reconstructed).
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(non_snake_case)]
pub struct Derivatives {
    pub CL_h: f64,
    pub CL_theta: f64,
    pub CM_h: f64,
    pub CM_theta: f64,
    pub CL_Dh: f64,
    pub CL_Dtheta: f64,
    pub CM_Dh: f64,
    pub CM_Dtheta: f64,
}

/// Nondimensional control derivatives of the two winglet rotations.
#[derive(Clone, Copy, Debug, PartialEq)]
#[allow(non_snake_case)]
pub struct ControlDerivatives {
    pub CL_dw1: f64,
    pub CL_dw2: f64,
    pub CM_dw1: f64,
    pub CM_dw2: f64,
}

/// Guideway roughness and its input calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct Guideway {
    /// A in Φ(Ω) = A/Ω² (ft).
    pub roughness_ft: f64,
    /// Length-averaging filter time constants, in τ_A units (report eq. 11a).
    pub filter_time_constants: [f64; 2],
    /// Input intensity scale k on the rms (RECONSTRUCTION.md, "Calibration").
    pub rms_scale: f64,
}

/// Winglet springs and dampers of the passive suspension (report eq. 19–20).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Passive {
    /// h_m = A_w ρU² c / 4 (ft·lb).
    pub hinge_moment_scale_ftlb: f64,
    /// ȳ_cp = y_cp / c.
    pub centre_of_pressure: f64,
    pub k1_ftlb_per_rad: f64,
    pub k2_ftlb_per_rad: f64,
    pub b1_ftlbs_per_rad: f64,
    pub b2_ftlbs_per_rad: f64,
}

/// LQR cost weights on y = (h̄_v'', θ_v'', gap_LE, gap_TE, δw1, δw2),
/// nondimensional, relative to heave acceleration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    pub heave_accel: f64,
    pub pitch_accel: f64,
    pub gap_le: f64,
    pub gap_te: f64,
    pub dw1: f64,
    pub dw2: f64,
}

impl Weights {
    pub fn as_array(&self) -> [f64; 6] {
        [
            self.heave_accel,
            self.pitch_accel,
            self.gap_le,
            self.gap_te,
            self.dw1,
            self.dw2,
        ]
    }
}

/// A seat station, in chords from the nose.
#[derive(Clone, Debug, PartialEq)]
pub struct Station {
    pub name: String,
    pub x: f64,
}

/// A validated vehicle.
#[derive(Clone, Debug, PartialEq)]
pub struct Vehicle {
    pub name: String,
    pub geometry: Geometry,
    pub flight: Flight,
    pub derivatives: Derivatives,
    pub control: ControlDerivatives,
    pub guideway: Guideway,
    pub passive: Passive,
    pub weights: Weights,
    /// Explicit active gains, if the file gives them (2 × 6).
    pub gains: Option<[[f64; 6]; 2]>,
    /// Seat stations, sorted from the nose back.
    pub stations: Vec<Station>,
}

impl Vehicle {
    /// The built-in TRACV of the 1977 study.
    pub fn tracv_1977() -> Vehicle {
        Vehicle::from_toml(BUILTIN_TRACV_1977, "built-in tracv-1977")
            .expect("the built-in vehicle file is valid")
    }

    /// Load and validate a vehicle file.
    pub fn from_file(path: &Path) -> Result<Vehicle, VehicleError> {
        let text = std::fs::read_to_string(path).map_err(|source| VehicleError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Vehicle::from_toml(&text, &path.display().to_string())
    }

    /// Parse and validate vehicle TOML; `origin` names the source in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Vehicle, VehicleError> {
        let raw: RawVehicle = toml::from_str(text).map_err(|e| VehicleError::Syntax {
            origin: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let mut v = Validator { text, origin };
        use Rule::*;
        let g = &raw.geometry;
        let geometry = Geometry {
            chord_ft: v.num("geometry.chord_ft", &g.chord_ft, Positive)?,
            width_ft: v.num("geometry.width_ft", &g.width_ft, Positive)?,
            winglet_span_ft: v.num("geometry.winglet_span_ft", &g.winglet_span_ft, Positive)?,
            winglet_gap_ft: v.num("geometry.winglet_gap_ft", &g.winglet_gap_ft, Positive)?,
            trailing_edge_height_ft: v.num(
                "geometry.trailing_edge_height_ft",
                &g.trailing_edge_height_ft,
                Positive,
            )?,
            x_cg: v.num("geometry.x_cg", &g.x_cg, UnitInterval)?,
            radius_of_gyration: v.num(
                "geometry.radius_of_gyration",
                &g.radius_of_gyration,
                Positive,
            )?,
        };
        let f = &raw.flight;
        let flight = Flight {
            speed_fps: v.num("flight.speed_fps", &f.speed_fps, Positive)?,
            air_density: v.num("flight.air_density", &f.air_density, Positive)?,
            alpha0_rad: v.num("flight.alpha0_rad", &f.alpha0_rad, Finite)?,
            weight_lb: v.num("flight.weight_lb", &f.weight_lb, Positive)?,
            pitch_inertia_slugft2: v.num(
                "flight.pitch_inertia_slugft2",
                &f.pitch_inertia_slugft2,
                Positive,
            )?,
            lift_coefficient: v.num("flight.lift_coefficient", &f.lift_coefficient, Positive)?,
            relative_density: v.num("flight.relative_density", &f.relative_density, Positive)?,
            tau_dynamic_s: v.num("flight.tau_dynamic_s", &f.tau_dynamic_s, Positive)?,
            tau_aero_s: v.num("flight.tau_aero_s", &f.tau_aero_s, Positive)?,
        };
        let d = &raw.derivatives;
        let derivatives = Derivatives {
            CL_h: v.num("derivatives.CL_h", &d.CL_h, Finite)?,
            CL_theta: v.num("derivatives.CL_theta", &d.CL_theta, Finite)?,
            CM_h: v.num("derivatives.CM_h", &d.CM_h, Finite)?,
            CM_theta: v.num("derivatives.CM_theta", &d.CM_theta, Finite)?,
            CL_Dh: v.num("derivatives.CL_Dh", &d.CL_Dh, Finite)?,
            CL_Dtheta: v.num("derivatives.CL_Dtheta", &d.CL_Dtheta, Finite)?,
            CM_Dh: v.num("derivatives.CM_Dh", &d.CM_Dh, Finite)?,
            CM_Dtheta: v.num("derivatives.CM_Dtheta", &d.CM_Dtheta, Finite)?,
        };
        let c = &raw.control_derivatives;
        let control = ControlDerivatives {
            CL_dw1: v.num("control_derivatives.CL_dw1", &c.CL_dw1, Finite)?,
            CL_dw2: v.num("control_derivatives.CL_dw2", &c.CL_dw2, Finite)?,
            CM_dw1: v.num("control_derivatives.CM_dw1", &c.CM_dw1, Finite)?,
            CM_dw2: v.num("control_derivatives.CM_dw2", &c.CM_dw2, Finite)?,
        };
        let gw = &raw.guideway;
        let tc = gw.filter_time_constants.get_ref();
        for (i, &t) in tc.iter().enumerate() {
            v.check(
                &format!("guideway.filter_time_constants[{i}]"),
                t,
                gw.filter_time_constants.span().start,
                Positive,
            )?;
        }
        let guideway = Guideway {
            roughness_ft: v.num("guideway.roughness_ft", &gw.roughness_ft, Positive)?,
            filter_time_constants: *tc,
            rms_scale: v.num("guideway.rms_scale", &gw.rms_scale, Positive)?,
        };
        let p = &raw.passive;
        let passive = Passive {
            hinge_moment_scale_ftlb: v.num(
                "passive.hinge_moment_scale_ftlb",
                &p.hinge_moment_scale_ftlb,
                Positive,
            )?,
            centre_of_pressure: v.num(
                "passive.centre_of_pressure",
                &p.centre_of_pressure,
                Positive,
            )?,
            k1_ftlb_per_rad: v.num("passive.K1_ftlb_per_rad", &p.K1_ftlb_per_rad, NonNegative)?,
            k2_ftlb_per_rad: v.num("passive.K2_ftlb_per_rad", &p.K2_ftlb_per_rad, NonNegative)?,
            b1_ftlbs_per_rad: v.num("passive.B1_ftlbs_per_rad", &p.B1_ftlbs_per_rad, Positive)?,
            b2_ftlbs_per_rad: v.num("passive.B2_ftlbs_per_rad", &p.B2_ftlbs_per_rad, Positive)?,
        };
        let w = &raw.active.weights;
        let weights = Weights {
            heave_accel: v.num("active.weights.heave_accel", &w.heave_accel, NonNegative)?,
            pitch_accel: v.num("active.weights.pitch_accel", &w.pitch_accel, NonNegative)?,
            gap_le: v.num("active.weights.gap_le", &w.gap_le, NonNegative)?,
            gap_te: v.num("active.weights.gap_te", &w.gap_te, NonNegative)?,
            dw1: v.num("active.weights.dw1", &w.dw1, Positive)?,
            dw2: v.num("active.weights.dw2", &w.dw2, Positive)?,
        };
        let gains = match &raw.active.gains {
            None => None,
            Some(s) => {
                for (r, row) in s.get_ref().iter().enumerate() {
                    for (c, &g) in row.iter().enumerate() {
                        v.check(
                            &format!("active.gains[{r}][{c}]"),
                            g,
                            s.span().start,
                            Finite,
                        )?;
                    }
                }
                Some(*s.get_ref())
            }
        };
        let mut stations = Vec::new();
        for (name, x) in &raw.stations {
            let x = v.num(&format!("stations.{name}"), x, Finite)?;
            stations.push(Station {
                name: name.clone(),
                x,
            });
        }
        stations.sort_by(|a, b| a.x.total_cmp(&b.x));
        Ok(Vehicle {
            name: raw.name.unwrap_or_else(|| origin.to_string()),
            geometry,
            flight,
            derivatives,
            control,
            guideway,
            passive,
            weights,
            gains,
            stations,
        })
    }

    /// (2μ)^½ = τ_D/τ_A.
    pub fn sqrt_2mu(&self) -> f64 {
        (2.0 * self.flight.relative_density).sqrt()
    }

    /// The station named `name`, or a station at `x` chords given as a number.
    pub fn station(&self, name: &str) -> Option<Station> {
        self.stations.iter().find(|s| s.name == name).cloned()
    }
}

#[derive(Clone, Copy)]
enum Rule {
    Finite,
    Positive,
    NonNegative,
    UnitInterval,
}

struct Validator<'a> {
    text: &'a str,
    origin: &'a str,
}

impl Validator<'_> {
    fn num(&mut self, key: &str, value: &Num, rule: Rule) -> Result<f64, VehicleError> {
        let x = *value.get_ref();
        self.check(key, x, value.span().start, rule)?;
        Ok(x)
    }

    fn check(&mut self, key: &str, x: f64, offset: usize, rule: Rule) -> Result<(), VehicleError> {
        let broken = match rule {
            _ if !x.is_finite() => Some("it must be a finite number"),
            Rule::Finite => None,
            Rule::Positive if x <= 0.0 => Some("it must be greater than 0"),
            Rule::NonNegative if x < 0.0 => Some("it must not be negative"),
            Rule::UnitInterval if !(x > 0.0 && x < 1.0) => {
                Some("it is a fraction of the chord and must lie strictly between 0 and 1")
            }
            _ => None,
        };
        match broken {
            None => Ok(()),
            Some(rule) => Err(VehicleError::Value {
                origin: self.origin.to_string(),
                line: line_of(self.text, offset),
                key: key.to_string(),
                value: format!("{x}"),
                rule: rule.to_string(),
            }),
        }
    }
}

/// 1-based line number of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_loads_with_the_reference_values() {
        let v = Vehicle::tracv_1977();
        assert_eq!(v.geometry.chord_ft, 150.0);
        assert_eq!(v.derivatives.CL_h, -192.81733053);
        assert_eq!(v.control.CM_dw2, -56.7949);
        assert_eq!(v.guideway.rms_scale, 2.81);
        let names: Vec<_> = v.stations.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["front", "cg", "rear"]);
        assert!((v.sqrt_2mu() - 2.912).abs() < 1e-3);
    }

    #[test]
    fn negative_chord_names_key_and_line() {
        let text = BUILTIN_TRACV_1977.replace("chord_ft = 150.0", "chord_ft = -150.0");
        let line = text
            .lines()
            .position(|l| l.starts_with("chord_ft"))
            .unwrap()
            + 1;
        let e = Vehicle::from_toml(&text, "t.toml").unwrap_err().to_string();
        assert!(e.contains("geometry.chord_ft"), "{e}");
        assert!(e.contains(&format!("line {line}")), "{e}");
        assert!(e.contains("greater than 0"), "{e}");
    }

    #[test]
    fn nan_and_negative_damper_are_refused() {
        let text = BUILTIN_TRACV_1977.replace("CM_h = -24.60643194", "CM_h = nan");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(
            e.contains("derivatives.CM_h") && e.contains("finite"),
            "{e}"
        );
        let text =
            BUILTIN_TRACV_1977.replace("B2_ftlbs_per_rad = 90760.0", "B2_ftlbs_per_rad = -1.0");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(e.contains("passive.B2_ftlbs_per_rad"), "{e}");
    }

    #[test]
    fn unknown_key_is_an_error_with_line() {
        let text = BUILTIN_TRACV_1977.replace("[flight]\n", "[flight]\nspeed_knots = 3.0\n");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(e.contains("speed_knots") && e.contains("line"), "{e}");
    }
}
