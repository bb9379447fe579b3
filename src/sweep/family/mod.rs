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
//! type. [`Family::parametric`] identifies the polynomial form of
//! [`ParametricSystem`] from [`Family::assemble`] by exact central differences
//! around the nominal point — S is multi-affine in the variables z = p or 1/p,
//! so the differences are exact up to rounding — then checks the expansion
//! against `assemble` at random points and refuses it, naming the entry, if
//! the family is not of that form (e.g. three swept parameters multiplied
//! together, or `sqrt(ks*ms)`).
pub mod model;
pub mod tracv;

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};

use super::parametric::{ParametricSystem, Term, VarMap};
use crate::lti::model::Model;
use crate::model::statespace::{Gains, Springs, Suspension};
use crate::model::vehicle::{Station, Vehicle};
pub use model::{ModelFamily, ModelParam};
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
    #[error("the base design failed: {0}")]
    Design(#[from] crate::analysis::AnalysisError),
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

    /// How each swept parameter becomes a polynomial variable.
    pub fn var_maps(&self) -> Result<Vec<VarMap>, FamilyError> {
        match &self.source {
            Source::Tracv(t) => Ok(t.params.iter().map(Param::var_map).collect()),
            Source::Model(_) => (0..self.names.len())
                .map(|k| self.detect_var_map(k))
                .collect(),
        }
    }

    /// z = p if S is affine in p along parameter `k` alone, else z = 1/p if
    /// it is affine in 1/p, else an error naming the entry.
    fn detect_var_map(&self, k: usize) -> Result<VarMap, FamilyError> {
        let p0 = self.nominal();
        let mut worst = (0.0, 0usize);
        for map in [VarMap::Identity, VarMap::Reciprocal] {
            if map == VarMap::Reciprocal && p0[k] == 0.0 {
                break;
            }
            let z0 = to_z(map, p0[k]);
            let at = |t: f64| {
                let mut p = p0.clone();
                let z = if z0 != 0.0 { z0 * (1.0 + t) } else { t };
                p[k] = from_z(map, z);
                let (mut s, d) = self.assemble(&p);
                s.extend(d);
                s
            };
            let (lo, hi) = (at(-0.5), at(0.5));
            let mid = [(-0.25, at(-0.25)), (0.3, at(0.3))];
            let norm = lo
                .iter()
                .chain(&hi)
                .fold(0.0f64, |a, x| a.max(x.abs()))
                .max(1e-300);
            let mut err = (0.0f64, 0usize);
            for (t, s) in &mid {
                let w = t + 0.5; // from t = −0.5 to 0.5
                for e in 0..s.len() {
                    let line = lo[e] + w * (hi[e] - lo[e]);
                    let d = (s[e] - line).abs() / norm;
                    if !(d <= err.0) {
                        err = (if d.is_nan() { f64::INFINITY } else { d }, e);
                    }
                }
            }
            if err.0 <= 1e-10 {
                return Ok(map);
            }
            if map == VarMap::Identity {
                worst = err;
            }
        }
        Err(FamilyError::NotMultiAffine(format!(
            "parameter `{}` enters {} neither affinely nor as 1/{} (deviation from a line {:.1e} relative), \
             which the sweep kernels' expansion (S = S̄ + Σ δ_k L_k + Σ δ_k δ_l Q_kl in z = p or 1/p) cannot \
             represent; sweep a parameter that enters linearly (e.g. write the model in terms of it)",
            self.names[k],
            self.entry_name(worst.1),
            self.names[k],
            worst.0
        )))
    }

    /// The kernels' form of the family, verified at random points: the exact
    /// polynomial expansion where the family has one; for a model file
    /// without one, expression programs (chosen automatically).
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
    /// polynomial form: `bench` compares the two), verified at random points.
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
        self.verify(&sys, &nominal)?;
        Ok(sys)
    }

    /// The exact polynomial expansion (S and the noise column), verified at
    /// random points.
    pub fn polynomial(&self) -> Result<ParametricSystem, FamilyError> {
        let nominal = self.nominal();
        let maps = self.var_maps()?;
        let centre: Vec<f64> = nominal
            .iter()
            .zip(&maps)
            .map(|(&p, &m)| to_z(m, p))
            .collect();
        // Identified over S's entries and then the noise column's.
        let stacked = |p: &[f64]| {
            let (mut s, d) = self.assemble(p);
            s.extend(d);
            s
        };
        let eval_z = |z: &[f64]| {
            let p: Vec<f64> = z.iter().zip(&maps).map(|(&z, &m)| from_z(m, z)).collect();
            stacked(&p)
        };
        let s0 = stacked(&nominal);
        let n = self.n_states();
        let s_len = s0.len() - n;
        let m = s_len / n - n;
        let np = nominal.len();
        let step: Vec<f64> = centre
            .iter()
            .map(|&z| if z != 0.0 { 0.5 * z.abs() } else { 1.0 })
            .collect();
        let shifted = |pairs: &[(usize, f64)]| {
            let mut z = centre.clone();
            for &(k, s) in pairs {
                z[k] += s * step[k];
            }
            eval_z(&z)
        };
        let norm = s0.iter().fold(0.0f64, |a, x| a.max(x.abs())).max(1e-300);
        let mut terms = Vec::new();
        let push =
            |terms: &mut Vec<Term>, entry: usize, a: usize, b: usize, coef: f64, size: f64| {
                if (coef * size).abs() > 1e-13 * norm {
                    terms.push(Term {
                        entry: entry as u32,
                        a: a as u32,
                        b: b as u32,
                        coef,
                    });
                }
            };
        for (k, &h) in step.iter().enumerate() {
            let plus = shifted(&[(k, 1.0)]);
            let minus = shifted(&[(k, -1.0)]);
            for e in 0..s0.len() {
                let lin = (plus[e] - minus[e]) / (2.0 * h);
                push(&mut terms, e, k + 1, 0, lin, h);
            }
        }
        for k in 0..np {
            for l in 0..k {
                let pp = shifted(&[(k, 1.0), (l, 1.0)]);
                let pm = shifted(&[(k, 1.0), (l, -1.0)]);
                let mp = shifted(&[(k, -1.0), (l, 1.0)]);
                let mm = shifted(&[(k, -1.0), (l, -1.0)]);
                for e in 0..s0.len() {
                    let q = (pp[e] - pm[e] - mp[e] + mm[e]) / (4.0 * step[k] * step[l]);
                    push(&mut terms, e, k + 1, l + 1, q, step[k] * step[l]);
                }
            }
        }
        let sys = ParametricSystem {
            programs: Default::default(),
            n_states: n,
            n_outputs: m,
            nominal: s0[..s_len].to_vec(),
            noise: s0[s_len..].to_vec(),
            vars: maps.iter().copied().zip(centre.iter().copied()).collect(),
            terms,
        };
        self.verify(&sys, &nominal)?;
        Ok(sys)
    }

    /// Check the expansion against direct assembly at random points within
    /// ±90 % of nominal (a zero nominal: −1…1).
    fn verify(&self, sys: &ParametricSystem, nominal: &[f64]) -> Result<(), FamilyError> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x7AC7);
        let mut got = vec![0.0; sys.nominal.len() + sys.n_states];
        for _ in 0..24 {
            let p: Vec<f64> = nominal
                .iter()
                .map(|&x| {
                    if x != 0.0 {
                        x * rng.random_range(0.1..1.9)
                    } else {
                        rng.random_range(-1.0..1.0)
                    }
                })
                .collect();
            let (mut want, d) = self.assemble(&p);
            want.extend(d);
            sys.evaluate(&p, &mut got);
            let scale = want.iter().fold(0.0f64, |a, x| a.max(x.abs())).max(1e-300);
            let (worst, at) = want
                .iter()
                .zip(&got)
                .enumerate()
                .map(|(e, (a, b))| ((a - b).abs(), e))
                .fold((0.0, 0), |w, x| if !(x.0 <= w.0) { x } else { w });
            if !(worst <= 1e-9 * scale) {
                return Err(FamilyError::NotMultiAffine(format!(
                    "the parameters {} enter {} of {} as a product of three or more of them \
                     (or nonlinearly), which the sweep kernels cannot represent (expansion error {:.1e} \
                     relative); sweep fewer of them together",
                    self.names.join(", "),
                    self.entry_name(at),
                    self.label(),
                    worst / scale
                )));
            }
        }
        Ok(())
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

fn to_z(map: VarMap, p: f64) -> f64 {
    match map {
        VarMap::Identity => p,
        VarMap::Reciprocal => 1.0 / p,
    }
}

fn from_z(map: VarMap, z: f64) -> f64 {
    to_z(map, z)
}
