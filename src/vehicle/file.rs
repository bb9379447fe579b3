//! The vehicle file: a raw serde image of the TOML (`deny_unknown_fields`, spans
//! kept for line numbers) and the validated [`Vehicle`] the rest of the program
//! uses. The report's TRACV (`tracv-1977.toml`) is built in as the default.
//!
//! Units follow the file: dimensional inputs in ft, s, lb, slug, rad; stability
//! and control derivatives are nondimensional (heights over chord, dynamic time
//! t/τ_D), exactly as in `RECONSTRUCTION.md`. The dimensional inputs fix μ, τ_A,
//! τ_D, C_L0, h_m, ȳ_cp and k̄_y ([`Derived`]): a file may leave those keys out
//! (they are derived) or state them (the stated value is used, and refused if it
//! is more than 1 % from the derived one).
use crate::error::{ErrorKind, Kinded};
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
    #[error(
        "{origin}, line {line}: `{key}` = {stated} contradicts the dimensional inputs: {formula} from {inputs} gives {derived:.6} ({:.2} % apart; more than {:.0} % is refused). Correct one of them, or leave `{key}` out to derive it",
        100.0 * relative_difference(*.stated, *.derived),
        100.0 * CONSISTENCY_TOLERANCE
    )]
    Contradiction {
        origin: String,
        line: usize,
        key: String,
        stated: f64,
        derived: f64,
        formula: String,
        inputs: String,
    },
}

/// |a − b| / |b| (∞ for b = 0 ≠ a).
pub fn relative_difference(stated: f64, derived: f64) -> f64 {
    if stated == derived {
        0.0
    } else {
        (stated - derived).abs() / derived.abs()
    }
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
    winglet_gap_ft: Option<Num>,
    trailing_edge_height_ft: Option<Num>,
    x_cg: Num,
    radius_of_gyration: Option<Num>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFlight {
    speed_fps: Num,
    air_density: Num,
    alpha0_rad: Option<Num>,
    weight_lb: Num,
    pitch_inertia_slugft2: Num,
    lift_coefficient: Option<Num>,
    relative_density: Option<Num>,
    tau_dynamic_s: Option<Num>,
    tau_aero_s: Option<Num>,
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
    hinge_moment_scale_ftlb: Option<Num>,
    centre_of_pressure: Option<Num>,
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
    /// Nominal winglet gap δ: descriptive only (see [`Vehicle`]).
    pub winglet_gap_ft: Option<f64>,
    /// Trailing-edge height h_TE: descriptive only (see [`Vehicle`]).
    pub trailing_edge_height_ft: Option<f64>,
    /// Centre of gravity from the nose, in chords.
    pub x_cg: f64,
    /// Pitch radius of gyration k̄_y = k_y/c; if the file leaves it out,
    /// (I_y/m)^½/c from `flight.pitch_inertia_slugft2` and `flight.weight_lb`.
    pub radius_of_gyration: f64,
}

/// Trim flight condition.
#[derive(Clone, Debug, PartialEq)]
///
/// The nondimensional values are the ones the model uses: the file's own where it
/// states them (checked against the dimensional inputs, see [`Derived`]), else
/// derived from the dimensional inputs.
pub struct Flight {
    pub speed_fps: f64,
    pub air_density: f64,
    /// Trim angle α₀: descriptive only (see [`Vehicle`]).
    pub alpha0_rad: Option<f64>,
    pub weight_lb: f64,
    pub pitch_inertia_slugft2: f64,
    /// Trim lift coefficient C_L0 = W/(½ρU²S); a dimensionless heave acceleration
    /// h̄'' is C_L0·ḧ/g.
    pub lift_coefficient: f64,
    /// Relative density μ = m/(ρSc); τ_D/τ_A = (2μ)^½.
    pub relative_density: f64,
    /// Dynamic time τ_D = τ_A·(2μ)^½ (s).
    pub tau_dynamic_s: f64,
    /// Aerodynamic time τ_A = c/U (s).
    pub tau_aero_s: f64,
}

/// Standard gravity in ft/s² (9.80665 m/s² exactly, 0.3048 m/ft exactly).
pub const G_FTS2: f64 = 9.80665 / 0.3048;

/// A stated nondimensional value may differ from the one its dimensional inputs
/// fix by at most this fraction; more is refused as a contradiction.
pub const CONSISTENCY_TOLERANCE: f64 = 0.01;

/// The nondimensional values that the dimensional inputs fix (RECONSTRUCTION.md),
/// with S = c·width the planform area and m = W/g the mass:
///
/// ```text
///   μ = m/(ρ S c)     τ_A = c/U     τ_D = τ_A (2μ)^½     C_L0 = W/(½ρU²S)
///   h_m = A_w ρU² c/4, A_w = W_w c     ȳ_cp = (2/3) W_w/c     k̄_y = (I_y/m)^½/c
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Derived {
    pub relative_density: f64,
    pub tau_aero_s: f64,
    pub tau_dynamic_s: f64,
    pub lift_coefficient: f64,
    pub hinge_moment_scale_ftlb: f64,
    pub centre_of_pressure: f64,
    pub radius_of_gyration: f64,
}

impl Derived {
    /// From chord c, width, winglet span W_w (ft), speed U (ft/s), density ρ
    /// (slug/ft³), weight W (lb) and pitch inertia I_y (slug·ft²).
    #[allow(clippy::too_many_arguments)]
    pub fn from_dimensional(
        chord_ft: f64,
        width_ft: f64,
        winglet_span_ft: f64,
        speed_fps: f64,
        air_density: f64,
        weight_lb: f64,
        pitch_inertia_slugft2: f64,
    ) -> Derived {
        let (c, u, rho, w) = (chord_ft, speed_fps, air_density, weight_lb);
        let mass = w / G_FTS2;
        let area = c * width_ft;
        let rho_u2 = rho * u * u;
        let relative_density = mass / (rho * area * c);
        let tau_aero_s = c / u;
        Derived {
            relative_density,
            tau_aero_s,
            tau_dynamic_s: tau_aero_s * (2.0 * relative_density).sqrt(),
            lift_coefficient: w / (0.5 * rho_u2 * area),
            hinge_moment_scale_ftlb: winglet_span_ft * c * rho_u2 * c / 4.0,
            centre_of_pressure: 2.0 / 3.0 * winglet_span_ft / c,
            radius_of_gyration: (pitch_inertia_slugft2 / mass).sqrt() / c,
        }
    }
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
    /// h_m = A_w ρU² c / 4 (ft·lb), A_w = W_w·c; the file's value if stated.
    pub hinge_moment_scale_ftlb: f64,
    /// ȳ_cp = y_cp / c = (2/3) W_w/c; the file's value if stated.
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
///
/// Dimensional inputs fix the nondimensional values the model uses ([`Derived`]);
/// a file may state those values too (the report's own numbers), and then a
/// stated value more than [`CONSISTENCY_TOLERANCE`] from the derived one is
/// refused. `geometry.winglet_gap_ft`, `geometry.trailing_edge_height_ft` and
/// `flight.alpha0_rad` are descriptive: in the report they fix the stability
/// derivatives through the Curtiss–Putman flow model (App. B, via ᾱ = α₀c/h_TE
/// and r₀), which this program does not contain — the file gives the derivatives
/// directly — so they are optional and enter no equation.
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
        let (g, f, p) = (&raw.geometry, &raw.flight, &raw.passive);
        // The dimensional inputs first: they fix the nondimensional values.
        let dim = v.dimensional(g, f)?;
        let dv = dim.derived();
        let geometry = v.geometry(g, f, &dim, &dv)?;
        let flight = v.flight(f, &dim, &dv)?;
        let (hinge_moment_scale_ftlb, centre_of_pressure) = v.winglet_hinge(g, p, &dv)?;
        let derivatives = v.derivatives(&raw.derivatives)?;
        let control = v.control(&raw.control_derivatives)?;
        let guideway = v.guideway(&raw.guideway)?;
        let passive = v.passive(p, hinge_moment_scale_ftlb, centre_of_pressure)?;
        let weights = v.weights(&raw.active.weights)?;
        let gains = v.gains(&raw.active.gains)?;
        let stations = v.stations(&raw.stations)?;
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
    fn opt(
        &mut self,
        key: &str,
        value: &Option<Num>,
        rule: Rule,
    ) -> Result<Option<f64>, VehicleError> {
        value.as_ref().map(|x| self.num(key, x, rule)).transpose()
    }

    /// The stated value of a nondimensional key, checked against the value its
    /// dimensional inputs give (`from` = (formula, input keys)); or, where the
    /// file leaves it out, the derived value, which must be a positive finite
    /// number (`line_at`: where the inputs are, for that message).
    fn stated_or_derived(
        &mut self,
        key: &str,
        stated: &Option<Num>,
        derived: f64,
        from: (&str, &str),
        line_at: usize,
    ) -> Result<f64, VehicleError> {
        match stated {
            Some(x) => {
                let x = self.num(key, x, Rule::Positive)?;
                self.consistent_value(key, x, stated.as_ref().unwrap().span().start, derived, from.0, from.1)?;
                Ok(x)
            }
            None if derived.is_finite() && derived > 0.0 => Ok(derived),
            None => Err(VehicleError::Value {
                origin: self.origin.to_string(),
                line: line_of(self.text, line_at),
                key: key.to_string(),
                value: format!("{derived} (derived)"),
                rule: format!(
                    "it is left out, and {} from {} does not give a positive finite number: the dimensional inputs are out of range",
                    from.0, from.1
                ),
            }),
        }
    }

    /// A stated value against another value the model implies.
    fn consistent(
        &mut self,
        key: &str,
        stated: &Num,
        derived: f64,
        formula: &str,
        inputs: &str,
    ) -> Result<(), VehicleError> {
        self.consistent_value(
            key,
            *stated.get_ref(),
            stated.span().start,
            derived,
            formula,
            inputs,
        )
    }

    fn consistent_value(
        &mut self,
        key: &str,
        stated: f64,
        offset: usize,
        derived: f64,
        formula: &str,
        inputs: &str,
    ) -> Result<(), VehicleError> {
        // NaN/∞/0 derived values (inputs out of range) fail the comparison too.
        if relative_difference(stated, derived) <= CONSISTENCY_TOLERANCE {
            return Ok(());
        }
        Err(VehicleError::Contradiction {
            origin: self.origin.to_string(),
            line: line_of(self.text, offset),
            key: key.to_string(),
            stated,
            derived,
            formula: formula.to_string(),
            inputs: inputs.to_string(),
        })
    }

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

// Where each derived value comes from, for messages: (formula, input keys).
const MU: (&str, &str) = (
    "m/(rho*S*c) = W/(g*rho*c^2*width)",
    "`flight.weight_lb`, `flight.air_density`, `geometry.chord_ft`, `geometry.width_ft`",
);
const TAU_A: (&str, &str) = ("c/U", "`geometry.chord_ft`, `flight.speed_fps`");
const TAU_D: (&str, &str) = (
    "(c/U)*(2m/(rho*S*c))^(1/2)",
    "`geometry.chord_ft`, `flight.speed_fps`, `flight.weight_lb`, `flight.air_density`, `geometry.width_ft`",
);
const CL0: (&str, &str) = (
    "W/(rho*U^2*S/2)",
    "`flight.weight_lb`, `flight.air_density`, `flight.speed_fps`, `geometry.chord_ft`, `geometry.width_ft`",
);
const HM: (&str, &str) = (
    "A_w*rho*U^2*c/4 with A_w = W_w*c",
    "`geometry.winglet_span_ft`, `geometry.chord_ft`, `flight.air_density`, `flight.speed_fps`",
);
const YCP: (&str, &str) = (
    "(2/3)*W_w/c",
    "`geometry.winglet_span_ft`, `geometry.chord_ft`",
);
const KY: (&str, &str) = (
    "(I_y*g/W)^(1/2)/c",
    "`flight.pitch_inertia_slugft2`, `flight.weight_lb`, `geometry.chord_ft`",
);

/// The byte offset of a value in the file (for a derived value's message:
/// where its inputs are).
fn at(num: &Num) -> usize {
    num.span().start
}

/// The dimensional inputs, validated.
struct Dimensional {
    chord_ft: f64,
    width_ft: f64,
    winglet_span_ft: f64,
    speed_fps: f64,
    air_density: f64,
    weight_lb: f64,
    pitch_inertia_slugft2: f64,
}

impl Dimensional {
    /// The nondimensional values these inputs fix.
    fn derived(&self) -> Derived {
        Derived::from_dimensional(
            self.chord_ft,
            self.width_ft,
            self.winglet_span_ft,
            self.speed_fps,
            self.air_density,
            self.weight_lb,
            self.pitch_inertia_slugft2,
        )
    }
}

/// The stages of a vehicle file's validation, in the order its errors are
/// reported.
impl Validator<'_> {
    /// The dimensional inputs: chord, width, winglet span, speed, density,
    /// weight and pitch inertia, each positive.
    fn dimensional(&mut self, g: &RawGeometry, f: &RawFlight) -> Result<Dimensional, VehicleError> {
        use Rule::*;
        let v = self;
        let chord_ft = v.num("geometry.chord_ft", &g.chord_ft, Positive)?;
        let width_ft = v.num("geometry.width_ft", &g.width_ft, Positive)?;
        let winglet_span_ft = v.num("geometry.winglet_span_ft", &g.winglet_span_ft, Positive)?;
        let speed_fps = v.num("flight.speed_fps", &f.speed_fps, Positive)?;
        let air_density = v.num("flight.air_density", &f.air_density, Positive)?;
        let weight_lb = v.num("flight.weight_lb", &f.weight_lb, Positive)?;
        let pitch_inertia_slugft2 = v.num(
            "flight.pitch_inertia_slugft2",
            &f.pitch_inertia_slugft2,
            Positive,
        )?;
        Ok(Dimensional {
            chord_ft,
            width_ft,
            winglet_span_ft,
            speed_fps,
            air_density,
            weight_lb,
            pitch_inertia_slugft2,
        })
    }

    /// The geometry: the descriptive keys, the centre of gravity, and the
    /// radius of gyration as stated or derived.
    fn geometry(
        &mut self,
        g: &RawGeometry,
        f: &RawFlight,
        dim: &Dimensional,
        dv: &Derived,
    ) -> Result<Geometry, VehicleError> {
        use Rule::*;
        let v = self;
        Ok(Geometry {
            chord_ft: dim.chord_ft,
            width_ft: dim.width_ft,
            winglet_span_ft: dim.winglet_span_ft,
            winglet_gap_ft: v.opt("geometry.winglet_gap_ft", &g.winglet_gap_ft, Positive)?,
            trailing_edge_height_ft: v.opt(
                "geometry.trailing_edge_height_ft",
                &g.trailing_edge_height_ft,
                Positive,
            )?,
            x_cg: v.num("geometry.x_cg", &g.x_cg, UnitInterval)?,
            radius_of_gyration: v.stated_or_derived(
                "geometry.radius_of_gyration",
                &g.radius_of_gyration,
                dv.radius_of_gyration,
                KY,
                at(&f.pitch_inertia_slugft2),
            )?,
        })
    }

    /// The trim flight condition: μ, τ_A and τ_D as stated or derived (τ_D
    /// consistent with the τ_A and μ the model uses), α₀, C_L0.
    fn flight(
        &mut self,
        f: &RawFlight,
        dim: &Dimensional,
        dv: &Derived,
    ) -> Result<Flight, VehicleError> {
        let v = self;
        let dim_line = at(&f.speed_fps);
        let relative_density = v.stated_or_derived(
            "flight.relative_density",
            &f.relative_density,
            dv.relative_density,
            MU,
            dim_line,
        )?;
        let tau_aero_s = v.stated_or_derived(
            "flight.tau_aero_s",
            &f.tau_aero_s,
            dv.tau_aero_s,
            TAU_A,
            dim_line,
        )?;
        // τ_D against the dimensional inputs, and, where μ or τ_A is stated,
        // against the τ_A·(2μ)^½ of the values the model uses (the model takes
        // τ_D and (2μ)^½ separately, so they must agree with each other too).
        let tau_dynamic_s = v.stated_or_derived(
            "flight.tau_dynamic_s",
            &f.tau_dynamic_s,
            dv.tau_dynamic_s,
            TAU_D,
            dim_line,
        )?;
        let tau_used = tau_aero_s * (2.0 * relative_density).sqrt();
        let tau_dynamic_s = match &f.tau_dynamic_s {
            Some(stated) if f.relative_density.is_some() || f.tau_aero_s.is_some() => {
                v.consistent(
                    "flight.tau_dynamic_s",
                    stated,
                    tau_used,
                    "tau_A*(2*mu)^(1/2)",
                    "`flight.tau_aero_s`, `flight.relative_density` (as stated or derived)",
                )?;
                tau_dynamic_s
            }
            Some(_) => tau_dynamic_s,
            // Derived: from the values the model uses, so τ_D/τ_A = (2μ)^½ exactly.
            None => tau_used,
        };
        Ok(Flight {
            speed_fps: dim.speed_fps,
            air_density: dim.air_density,
            alpha0_rad: v.opt("flight.alpha0_rad", &f.alpha0_rad, Rule::Finite)?,
            weight_lb: dim.weight_lb,
            pitch_inertia_slugft2: dim.pitch_inertia_slugft2,
            lift_coefficient: v.stated_or_derived(
                "flight.lift_coefficient",
                &f.lift_coefficient,
                dv.lift_coefficient,
                CL0,
                dim_line,
            )?,
            relative_density,
            tau_dynamic_s,
            tau_aero_s,
        })
    }

    /// The winglets' hinge moment scale h_m and centre of pressure ȳ_cp, as
    /// stated or derived.
    fn winglet_hinge(
        &mut self,
        g: &RawGeometry,
        p: &RawPassive,
        dv: &Derived,
    ) -> Result<(f64, f64), VehicleError> {
        let hinge_moment_scale_ftlb = self.stated_or_derived(
            "passive.hinge_moment_scale_ftlb",
            &p.hinge_moment_scale_ftlb,
            dv.hinge_moment_scale_ftlb,
            HM,
            at(&g.winglet_span_ft),
        )?;
        let centre_of_pressure = self.stated_or_derived(
            "passive.centre_of_pressure",
            &p.centre_of_pressure,
            dv.centre_of_pressure,
            YCP,
            at(&g.winglet_span_ft),
        )?;
        Ok((hinge_moment_scale_ftlb, centre_of_pressure))
    }

    /// The stability derivatives, each finite.
    fn derivatives(&mut self, d: &RawDerivatives) -> Result<Derivatives, VehicleError> {
        use Rule::*;
        let v = self;
        Ok(Derivatives {
            CL_h: v.num("derivatives.CL_h", &d.CL_h, Finite)?,
            CL_theta: v.num("derivatives.CL_theta", &d.CL_theta, Finite)?,
            CM_h: v.num("derivatives.CM_h", &d.CM_h, Finite)?,
            CM_theta: v.num("derivatives.CM_theta", &d.CM_theta, Finite)?,
            CL_Dh: v.num("derivatives.CL_Dh", &d.CL_Dh, Finite)?,
            CL_Dtheta: v.num("derivatives.CL_Dtheta", &d.CL_Dtheta, Finite)?,
            CM_Dh: v.num("derivatives.CM_Dh", &d.CM_Dh, Finite)?,
            CM_Dtheta: v.num("derivatives.CM_Dtheta", &d.CM_Dtheta, Finite)?,
        })
    }

    /// The control derivatives, each finite.
    fn control(&mut self, c: &RawControl) -> Result<ControlDerivatives, VehicleError> {
        use Rule::*;
        let v = self;
        Ok(ControlDerivatives {
            CL_dw1: v.num("control_derivatives.CL_dw1", &c.CL_dw1, Finite)?,
            CL_dw2: v.num("control_derivatives.CL_dw2", &c.CL_dw2, Finite)?,
            CM_dw1: v.num("control_derivatives.CM_dw1", &c.CM_dw1, Finite)?,
            CM_dw2: v.num("control_derivatives.CM_dw2", &c.CM_dw2, Finite)?,
        })
    }

    /// The guideway: positive filter time constants, roughness and rms scale.
    fn guideway(&mut self, gw: &RawGuideway) -> Result<Guideway, VehicleError> {
        use Rule::*;
        let v = self;
        let tc = gw.filter_time_constants.get_ref();
        for (i, &t) in tc.iter().enumerate() {
            v.check(
                &format!("guideway.filter_time_constants[{i}]"),
                t,
                gw.filter_time_constants.span().start,
                Positive,
            )?;
        }
        Ok(Guideway {
            roughness_ft: v.num("guideway.roughness_ft", &gw.roughness_ft, Positive)?,
            filter_time_constants: *tc,
            rms_scale: v.num("guideway.rms_scale", &gw.rms_scale, Positive)?,
        })
    }

    /// The passive suspension: springs ≥ 0, dampers > 0, beside the hinge
    /// moment scale and centre of pressure already found.
    fn passive(
        &mut self,
        p: &RawPassive,
        hinge_moment_scale_ftlb: f64,
        centre_of_pressure: f64,
    ) -> Result<Passive, VehicleError> {
        use Rule::*;
        let v = self;
        Ok(Passive {
            hinge_moment_scale_ftlb,
            centre_of_pressure,
            k1_ftlb_per_rad: v.num("passive.K1_ftlb_per_rad", &p.K1_ftlb_per_rad, NonNegative)?,
            k2_ftlb_per_rad: v.num("passive.K2_ftlb_per_rad", &p.K2_ftlb_per_rad, NonNegative)?,
            b1_ftlbs_per_rad: v.num("passive.B1_ftlbs_per_rad", &p.B1_ftlbs_per_rad, Positive)?,
            b2_ftlbs_per_rad: v.num("passive.B2_ftlbs_per_rad", &p.B2_ftlbs_per_rad, Positive)?,
        })
    }

    /// The LQR weights: outputs ≥ 0, controls > 0.
    fn weights(&mut self, w: &RawWeights) -> Result<Weights, VehicleError> {
        use Rule::*;
        let v = self;
        Ok(Weights {
            heave_accel: v.num("active.weights.heave_accel", &w.heave_accel, NonNegative)?,
            pitch_accel: v.num("active.weights.pitch_accel", &w.pitch_accel, NonNegative)?,
            gap_le: v.num("active.weights.gap_le", &w.gap_le, NonNegative)?,
            gap_te: v.num("active.weights.gap_te", &w.gap_te, NonNegative)?,
            dw1: v.num("active.weights.dw1", &w.dw1, Positive)?,
            dw2: v.num("active.weights.dw2", &w.dw2, Positive)?,
        })
    }

    /// The explicit active gains, if given, each finite.
    fn gains(
        &mut self,
        gains: &Option<Spanned<[[f64; 6]; 2]>>,
    ) -> Result<Option<[[f64; 6]; 2]>, VehicleError> {
        match gains {
            None => Ok(None),
            Some(s) => {
                for (r, row) in s.get_ref().iter().enumerate() {
                    for (c, &g) in row.iter().enumerate() {
                        self.check(
                            &format!("active.gains[{r}][{c}]"),
                            g,
                            s.span().start,
                            Rule::Finite,
                        )?;
                    }
                }
                Ok(Some(*s.get_ref()))
            }
        }
    }

    /// The seat stations, each at a finite position, sorted from the nose back.
    fn stations(&mut self, raw: &BTreeMap<String, Num>) -> Result<Vec<Station>, VehicleError> {
        let mut stations = Vec::new();
        for (name, x) in raw {
            let x = self.num(&format!("stations.{name}"), x, Rule::Finite)?;
            stations.push(Station {
                name: name.clone(),
                x,
            });
        }
        stations.sort_by(|a, b| a.x.total_cmp(&b.x));
        Ok(stations)
    }
}

/// 1-based line number of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

impl Kinded for VehicleError {
    /// Every vehicle file error is bad input, a missing or unreadable file
    /// included (as for a sweep file: the user named it).
    fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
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
    /// The nondimensional keys the dimensional inputs can fix, with their lines
    /// in the built-in file.
    const DERIVABLE: [&str; 7] = [
        "lift_coefficient = 0.455",
        "relative_density = 4.24",
        "tau_dynamic_s = 1.456",
        "tau_aero_s = 0.5",
        "hinge_moment_scale_ftlb = 3.0121875e6",
        "centre_of_pressure = 0.0111111111",
        "radius_of_gyration = 0.306",
    ];

    fn without_derivable(text: &str) -> String {
        text.lines()
            .filter(|l| !DERIVABLE.iter().any(|d| l.starts_with(d)))
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn builtin_derived() -> Derived {
        let v = Vehicle::tracv_1977();
        Derived::from_dimensional(
            v.geometry.chord_ft,
            v.geometry.width_ft,
            v.geometry.winglet_span_ft,
            v.flight.speed_fps,
            v.flight.air_density,
            v.flight.weight_lb,
            v.flight.pitch_inertia_slugft2,
        )
    }

    #[test]
    fn builtin_stated_values_agree_with_its_dimensional_inputs_within_half_a_percent() {
        let v = Vehicle::tracv_1977();
        let d = builtin_derived();
        let pairs = [
            (
                "relative_density",
                v.flight.relative_density,
                d.relative_density,
            ),
            ("tau_aero_s", v.flight.tau_aero_s, d.tau_aero_s),
            ("tau_dynamic_s", v.flight.tau_dynamic_s, d.tau_dynamic_s),
            (
                "lift_coefficient",
                v.flight.lift_coefficient,
                d.lift_coefficient,
            ),
            (
                "hinge_moment_scale_ftlb",
                v.passive.hinge_moment_scale_ftlb,
                d.hinge_moment_scale_ftlb,
            ),
            (
                "centre_of_pressure",
                v.passive.centre_of_pressure,
                d.centre_of_pressure,
            ),
            (
                "radius_of_gyration",
                v.geometry.radius_of_gyration,
                d.radius_of_gyration,
            ),
        ];
        for (key, stated, derived) in pairs {
            let r = relative_difference(stated, derived);
            eprintln!(
                "{key}: stated {stated}, derived {derived:.6}, {:.3} %",
                100.0 * r
            );
            assert!(r < 0.005, "{key}: stated {stated} vs derived {derived}");
        }
    }

    #[test]
    fn omitted_nondimensional_values_are_derived() {
        let text = without_derivable(BUILTIN_TRACV_1977);
        for d in DERIVABLE {
            assert!(!text.contains(d), "{d} still in the text");
        }
        let got = Vehicle::from_toml(&text, "t").unwrap();
        let want = Vehicle::tracv_1977();
        let d = builtin_derived();
        assert_eq!(got.flight.relative_density, d.relative_density);
        assert_eq!(got.flight.lift_coefficient, d.lift_coefficient);
        assert_eq!(
            got.passive.hinge_moment_scale_ftlb,
            d.hinge_moment_scale_ftlb
        );
        // Derived τ_D keeps τ_D/τ_A = (2μ)^½ exactly.
        let ratio = got.flight.tau_dynamic_s / got.flight.tau_aero_s;
        assert!((ratio - got.sqrt_2mu()).abs() < 1e-15);
        for (g, w) in [
            (got.flight.relative_density, want.flight.relative_density),
            (got.flight.tau_aero_s, want.flight.tau_aero_s),
            (got.flight.tau_dynamic_s, want.flight.tau_dynamic_s),
            (got.flight.lift_coefficient, want.flight.lift_coefficient),
            (
                got.passive.hinge_moment_scale_ftlb,
                want.passive.hinge_moment_scale_ftlb,
            ),
            (
                got.passive.centre_of_pressure,
                want.passive.centre_of_pressure,
            ),
            (
                got.geometry.radius_of_gyration,
                want.geometry.radius_of_gyration,
            ),
        ] {
            assert!(relative_difference(w, g) < 0.005, "{g} vs {w}");
        }
    }

    #[test]
    fn halved_speed_scales_the_derived_values() {
        let text =
            without_derivable(BUILTIN_TRACV_1977).replace("speed_fps = 300.0", "speed_fps = 150.0");
        let slow = Vehicle::from_toml(&text, "t").unwrap();
        let fast = Vehicle::from_toml(&without_derivable(BUILTIN_TRACV_1977), "t").unwrap();
        let rel = |a: f64, b: f64| (a / b - 1.0).abs();
        assert!(rel(slow.flight.tau_aero_s, 2.0 * fast.flight.tau_aero_s) < 1e-15);
        assert!(rel(slow.flight.tau_dynamic_s, 2.0 * fast.flight.tau_dynamic_s) < 1e-15);
        assert!(
            rel(
                slow.flight.lift_coefficient,
                4.0 * fast.flight.lift_coefficient
            ) < 1e-15
        );
        assert!(
            rel(
                slow.passive.hinge_moment_scale_ftlb,
                fast.passive.hinge_moment_scale_ftlb / 4.0
            ) < 1e-15
        );
        assert_eq!(slow.flight.relative_density, fast.flight.relative_density);
    }

    #[test]
    fn a_contradiction_is_refused_with_both_numbers_and_the_keys() {
        // Halved speed with the report's τ_A = 0.5 s still stated: c/U = 1 s.
        let text = BUILTIN_TRACV_1977.replace("speed_fps = 300.0", "speed_fps = 150.0");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        let line = text
            .lines()
            .position(|l| l.starts_with("tau_aero_s"))
            .unwrap()
            + 1;
        for want in [
            "flight.tau_aero_s",
            "= 0.5",
            "gives 1.000000",
            "flight.speed_fps",
            "geometry.chord_ft",
            "50.00 %",
            &format!("line {line}"),
        ] {
            assert!(e.contains(want), "{want:?} missing from: {e}");
        }
        // A weight 1.5 % up: μ = m/(ρSc) becomes 4.318, 1.8 % from the stated 4.24.
        let text = BUILTIN_TRACV_1977.replace("weight_lb = 110000.0", "weight_lb = 111600.0");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(
            e.contains("`flight.relative_density` = 4.24")
                && e.contains("gives 4.318")
                && e.contains("flight.weight_lb"),
            "{e}"
        );
        // τ_D stated against a stated μ and τ_A it does not fit.
        let text = BUILTIN_TRACV_1977.replace("tau_dynamic_s = 1.456", "tau_dynamic_s = 1.6");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(
            e.contains("flight.tau_dynamic_s") && e.contains("1.6"),
            "{e}"
        );
    }

    #[test]
    fn descriptive_keys_are_optional() {
        let text: String = BUILTIN_TRACV_1977
            .lines()
            .filter(|l| {
                !(l.starts_with("alpha0_rad")
                    || l.starts_with("winglet_gap_ft")
                    || l.starts_with("trailing_edge_height_ft"))
            })
            .collect::<Vec<_>>()
            .join("\n");
        let v = Vehicle::from_toml(&text, "t").unwrap();
        assert_eq!(v.flight.alpha0_rad, None);
        let mut w = Vehicle::tracv_1977();
        w.flight.alpha0_rad = None;
        w.geometry.winglet_gap_ft = None;
        w.geometry.trailing_edge_height_ft = None;
        w.name = v.name.clone();
        assert_eq!(v, w);
    }

    #[test]
    fn out_of_range_dimensional_inputs_are_refused_when_deriving() {
        let text =
            without_derivable(BUILTIN_TRACV_1977).replace("speed_fps = 300.0", "speed_fps = 1e300");
        let e = Vehicle::from_toml(&text, "t").unwrap_err().to_string();
        assert!(
            e.contains("positive finite") && e.contains("speed_fps"),
            "{e}"
        );
    }
}
