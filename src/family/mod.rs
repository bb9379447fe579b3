//! A family of systems over named parameters, and its exact parametric
//! expansion for the kernels.
//!
//! A [`Family`] is a system S(p) = [A; C] (state matrix, then output rows) with
//! a noise column d(p), over a list of swept parameters p given by name. The
//! system comes from one of two sources:
//!
//! - [`tracv`]: the built-in vehicle, a suspension and its base design
//!   (`derivatives.CL_h`, `gain.dw1.h_r`, `path.th_r`, ...);
//! - [`model`]: any model file (`ks`, `ms`, `K[1,2]`, ...).
//!
//! Everything downstream (plans, backends, margins, certify) sees only this
//! type. [`Family::parametric`] gives the kernels' form: the exact
//! multi-affine expansion of [`exact`] (decided and expanded from the
//! expression tree, every monomial kept), or for a model file whose entries
//! have none (`sqrt(ks*ms)`, `1/(q - 1.37)`, `ks^2`), expression programs.
//! Seeded points compare either with [`Family::assemble`] as a check of the
//! implementation.
pub mod exact;
pub mod model;
pub mod parametric;
pub mod program;
pub mod tracv;

use crate::error::{ErrorKind, Kinded};
use crate::family::parametric::{ParametricSystem, VarMap};
use crate::lti::model::Model;
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{Gains, Springs, Suspension};
pub use exact::Scope;
pub use model::{ModelFamily, ModelParam};
use nalgebra::DMatrix;
pub use tracv::{parameter_names, Param, TracvFamily, CONTROL_DERIVATIVES, DERIVATIVES};

/// Why a family could not be built.
#[derive(Debug, thiserror::Error)]
pub enum FamilyError {
    #[error("unknown parameter `{name}`: {hint}")]
    UnknownParameter { name: String, hint: String },
    #[error("parameter `{name}` does not apply to the {suspension} suspension: {why}")]
    NotApplicable {
        name: String,
        suspension: Suspension,
        why: String,
    },
    #[error("parameter `{0}` is swept twice")]
    Duplicate(String),
    #[error("{0}")]
    NotMultiAffine(String),
    /// The exact form disagrees with direct assembly: a bug, not an input.
    #[error("internal inconsistency: {0}")]
    Inconsistent(String),
    #[error("the base design failed: {0}")]
    Design(#[from] crate::numeric::NumericError),
}

/// Where a family's systems come from.
#[derive(Clone, Debug)]
pub enum Source {
    Tracv(TracvFamily),
    Model(ModelFamily),
}

/// A system over named swept parameters.
#[derive(Clone, Debug)]
pub struct Family {
    /// The swept parameters, as written in the sweep file.
    pub names: Vec<String>,
    pub source: Source,
}

/// The outputs judged against ISO 2631 (accelerations): they are the first
/// `count` outputs of [`Family::output_names`].
#[derive(Clone, Debug, PartialEq)]
pub struct Judged {
    pub names: Vec<String>,
    /// Factor from the judged outputs' unit (after [`Family::output_scales`])
    /// to m/s².
    pub unit_ms2: f64,
    /// Written before each judged name in the peak-PSD column, with its unit.
    pub peak_psd_prefix: &'static str,
}

impl Family {
    /// A family of the built-in TRACV. `gains`/`springs` default to the
    /// vehicle's design.
    pub fn new(
        vehicle: Vehicle,
        suspension: Suspension,
        names: &[String],
        stations: Vec<Station>,
        gains: Option<Gains>,
        springs: Option<Springs>,
    ) -> Result<Family, FamilyError> {
        check_duplicates(names)?;
        let t = TracvFamily::new(vehicle, suspension, names, stations, gains, springs)?;
        Ok(Family {
            names: names.to_vec(),
            source: Source::Tracv(t),
        })
    }

    /// A family of a model file's closed loop.
    pub fn from_model(model: Model, names: &[String]) -> Result<Family, FamilyError> {
        check_duplicates(names)?;
        let m = ModelFamily::new(model, names)?;
        Ok(Family {
            names: names.to_vec(),
            source: Source::Model(m),
        })
    }

    /// The TRACV source, if this is one.
    pub fn tracv(&self) -> Option<&TracvFamily> {
        match &self.source {
            Source::Tracv(t) => Some(t),
            Source::Model(_) => None,
        }
    }

    /// The model source, if this is one.
    pub fn model(&self) -> Option<&ModelFamily> {
        match &self.source {
            Source::Model(m) => Some(m),
            Source::Tracv(_) => None,
        }
    }

    /// The TRACV suspension, if this is a TRACV family.
    pub fn suspension(&self) -> Option<Suspension> {
        self.tracv().map(|t| t.suspension)
    }

    /// "the active suspension" or "the model `quarter-car`", for messages.
    pub fn label(&self) -> String {
        match &self.source {
            Source::Tracv(t) => format!("the {} suspension", t.suspension),
            Source::Model(m) => format!("the model `{}`", m.model.name),
        }
    }

    /// Nominal value of each swept parameter.
    pub fn nominal(&self) -> Vec<f64> {
        match &self.source {
            Source::Tracv(t) => t.nominal(),
            Source::Model(m) => m.nominal(),
        }
    }

    /// S(p) = [A; C] row-major and the noise column d (direct assembly).
    pub fn assemble(&self, p: &[f64]) -> (Vec<f64>, Vec<f64>) {
        match &self.source {
            Source::Tracv(t) => t.assemble(p),
            Source::Model(m) => m.assemble(p),
        }
    }

    /// Number of states n.
    pub fn n_states(&self) -> usize {
        match &self.source {
            Source::Tracv(t) => t.system(&t.nominal()).n(),
            Source::Model(m) => m.model.n_states(),
        }
    }

    /// The state matrix A(p) (closed loop) by direct assembly.
    pub fn state_matrix(&self, p: &[f64]) -> DMatrix<f64> {
        match &self.source {
            // One assembly, no output rows: margins and certify call this in
            // their inner loops.
            Source::Tracv(t) => t.system(p).a,
            Source::Model(m) => {
                let n = m.model.n_states();
                let (s, _) = m.assemble(p);
                DMatrix::from_row_slice(n, n, &s[..n * n])
            }
        }
    }

    /// Output names in the order of S's output rows.
    pub fn output_names(&self) -> Vec<String> {
        match &self.source {
            Source::Tracv(t) => t.output_names(),
            Source::Model(m) => m.output_names(),
        }
    }

    /// Unit of each output row after [`Family::output_scales`] (TRACV: `g`
    /// for accelerations, `in` for gaps; a model: its `[outputs.*]` unit).
    pub fn output_units(&self) -> Vec<String> {
        match &self.source {
            Source::Tracv(t) => t
                .output_names()
                .iter()
                .map(|n| if n.starts_with("accel_g") { "g" } else { "in" }.to_string())
                .collect(),
            Source::Model(m) => m
                .order
                .iter()
                .map(|&i| m.model.output_units[i].clone())
                .collect(),
        }
    }

    /// Unit of each swept parameter, in [`Family::names`] order (TRACV:
    /// [`tracv::parameter_unit`]; a model: its `[parameters.units]`, "" for
    /// a parameter without one and for a gain entry `K[i,j]`).
    pub fn parameter_units(&self) -> Vec<String> {
        match &self.source {
            Source::Tracv(_) => self
                .names
                .iter()
                .map(|n| tracv::parameter_unit(n).to_string())
                .collect(),
            Source::Model(m) => m
                .params
                .iter()
                .map(|p| match p {
                    model::ModelParam::Parameter(i) => m.model.param_units[*i].clone(),
                    model::ModelParam::Gain(..) => String::new(),
                })
                .collect(),
        }
    }

    /// A swept parameter's name with its unit, for an axis: "ks (N/m)", or
    /// the name alone where it has no unit.
    pub fn axis_label(&self, k: usize) -> String {
        match self.parameter_units().get(k).filter(|u| !u.is_empty()) {
            Some(u) => format!("{} ({u})", self.names[k]),
            None => self.names[k].clone(),
        }
    }

    /// Unit factor of each output row (TRACV: nondimensional → g or inches;
    /// a model's outputs are in their own units: 1).
    pub fn output_scales(&self) -> Vec<f64> {
        match &self.source {
            Source::Tracv(t) => t.output_scales(),
            Source::Model(m) => vec![1.0; m.order.len()],
        }
    }

    /// The outputs judged against ISO 2631, or why there is no common unit.
    pub fn judged(&self) -> Result<Judged, String> {
        match &self.source {
            Source::Tracv(t) => Ok(Judged {
                names: t.stations.iter().map(|s| s.name.clone()).collect(),
                unit_ms2: crate::analysis::iso2631::G_MS2,
                peak_psd_prefix: "peak_psd_g2_per_hz_",
            }),
            Source::Model(m) => m.judged(),
        }
    }

    /// Length of the equations' time unit in seconds (TRACV: τ_D; eigenvalues
    /// are in 1/time unit).
    pub fn seconds_per_time_unit(&self) -> f64 {
        match &self.source {
            Source::Tracv(t) => t.vehicle.flight.tau_dynamic_s,
            Source::Model(m) => m.model.seconds_per_unit,
        }
    }

    /// The time unit's name as printed beside eigenvalues ("tau_D" for TRACV).
    pub fn time_unit_name(&self) -> String {
        match &self.source {
            Source::Tracv(_) => "tau_D".into(),
            Source::Model(m) => m.model.time_unit.clone(),
        }
    }

    /// True when parameter `k`'s value is a factor (nominal 1), not a quantity.
    pub fn is_scale(&self, k: usize) -> bool {
        match &self.source {
            Source::Tracv(t) => t.params[k].is_scale(),
            Source::Model(_) => false,
        }
    }

    /// A text that changes whenever the systems may (checkpoint identity).
    pub fn fingerprint(&self) -> String {
        match &self.source {
            Source::Tracv(t) => format!("{:?}", t.vehicle),
            Source::Model(m) => format!("{:?}{:?}", m.model, m.base_gain),
        }
    }

    /// Entry `e` of S (then the noise column) as a user would name it:
    /// `A[2,3]`, `C[body_accel,1]`, `E[2,1]`.
    pub fn entry_name(&self, e: usize) -> String {
        let n = self.n_states();
        let (r, c) = (e / n, e % n);
        match &self.source {
            Source::Model(m) if r < n => format!(
                "A[{},{}] (closed loop: {})",
                r + 1,
                c + 1,
                m.entry_text(r, c)
            ),
            _ if r < n => format!("A[{},{}]", r + 1, c + 1),
            _ if r < n + self.output_names().len() => {
                format!("C[{},{}]", self.output_names()[r - n], c + 1)
            }
            _ => format!("E[{},1]", c + 1),
        }
    }

    /// The kernels' form of the family: the exact polynomial expansion
    /// where the family has one ([`exact`]); for a model file without one,
    /// expression programs (chosen automatically).
    pub fn parametric(&self) -> Result<ParametricSystem, FamilyError> {
        match (self.polynomial(), &self.source) {
            (Ok(sys), _) => Ok(sys),
            (Err(FamilyError::NotMultiAffine(why)), Source::Model(_)) => {
                self.programmed().map_err(|e| {
                    FamilyError::NotMultiAffine(format!("{why}; and no expression program: {e}"))
                })
            }
            (Err(e), _) => Err(e),
        }
    }

    /// A model family as expression programs (whether or not it has a
    /// polynomial form: `bench` compares the two), checked against direct
    /// assembly at seeded points.
    pub fn programmed(&self) -> Result<ParametricSystem, FamilyError> {
        let Source::Model(m) = &self.source else {
            return Err(FamilyError::NotMultiAffine(
                "expression programs are built from a model file's expressions".into(),
            ));
        };
        let nominal = self.nominal();
        let (s0, noise) = self.assemble(&nominal);
        let n = self.n_states();
        let sys = ParametricSystem {
            n_states: n,
            n_outputs: s0.len() / n - n,
            nominal: s0,
            noise,
            vars: vec![(VarMap::Identity, 0.0); nominal.len()],
            terms: Vec::new(),
            programs: m.programs().map_err(FamilyError::NotMultiAffine)?,
        };
        self.check_against_assembly(&sys, Scope::Whole)?;
        Ok(sys)
    }

    /// The exact multi-affine expansion of S and the noise column
    /// ([`exact`]), or the entry and parameter that have none.
    pub fn polynomial(&self) -> Result<ParametricSystem, FamilyError> {
        self.exact_form(Scope::Whole)
    }
}

fn check_duplicates(names: &[String]) -> Result<(), FamilyError> {
    for (i, n) in names.iter().enumerate() {
        if names[..i].contains(n) {
            return Err(FamilyError::Duplicate(n.clone()));
        }
    }
    Ok(())
}
/// Every parameter of `model` and every entry `K[i,j]` of its gain for which
/// `changes(family, x0, x1)` holds: the one-parameter family of that name,
/// moved from its nominal x0 to x1 = 1.5·x0 (1 from 0).
pub fn model_parameter_names(
    model: &Model,
    changes: impl Fn(&Family, f64, f64) -> bool,
) -> Result<Vec<String>, FamilyError> {
    let all = Family::from_model(model.clone(), &[])?;
    let mut names: Vec<String> = model.param_names.clone();
    if let Some(k) = all.model().and_then(|m| m.base_gain.as_ref()) {
        for r in 0..k.nrows() {
            for c in 0..k.ncols() {
                names.push(format!("K[{},{}]", r + 1, c + 1));
            }
        }
    }
    let mut keep = Vec::new();
    for name in names {
        let fam = Family::from_model(model.clone(), std::slice::from_ref(&name))?;
        let x0 = fam.nominal()[0];
        let x1 = if x0 != 0.0 { 1.5 * x0 } else { 1.0 };
        if changes(&fam, x0, x1) {
            keep.push(name);
        }
    }
    Ok(keep)
}

/// The family over every parameter of `model` and every gain entry `K[i,j]`
/// that changes its closed-loop state matrix (the test of
/// `robust::applicable_parameters`): the family a model's `margins` run over.
pub fn model_parameters(model: &Model) -> Result<Family, FamilyError> {
    let keep = model_parameter_names(model, |f, x0, x1| {
        f.state_matrix(&[x0]) != f.state_matrix(&[x1])
    })?;
    Family::from_model(model.clone(), &keep)
}

impl Kinded for FamilyError {
    fn kind(&self) -> ErrorKind {
        match self {
            FamilyError::Design(e) => e.kind(),
            FamilyError::Inconsistent(_) => ErrorKind::Other,
            _ => ErrorKind::BadInput,
        }
    }
}
