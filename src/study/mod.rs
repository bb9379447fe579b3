//! One suspension analysed the way the report does: modes, Lyapunov rms of every
//! output, acceleration spectra, one-third-octave band rms against ISO 2631:1978
//! and the ISO 2631-1:1997 W_k-weighted rms. `analyze` prints one of these;
//! `report` builds one per suspension and compares them with the paper.
pub mod report;
pub mod robust;

use nalgebra::Complex;

use crate::analysis::iso2631::{self, Boundary1978, Exposure, Weighting, G_MS2};
use crate::analysis::modes::Mode;
use crate::analysis::octave::{band_mean_squares, third_octave_bands, Band};
use crate::analysis::spectra::log_grid;
use crate::analysis::transient::History;
use crate::design::lqr;
use crate::numeric::eig::eigenvalues;
use crate::numeric::NumericError;
use crate::vehicle::file::{Station, Vehicle};
use crate::vehicle::statespace::{
    self, outputs, report_initial_state, Gains, Output, Quantity, Springs, Suspension, System,
};

/// Band range of the report's comparisons (band centres, Hz).
pub const BANDS_LO_HZ: f64 = 0.1;
pub const BANDS_HI_HZ: f64 = 80.0;

/// What a study needs besides the vehicle.
#[derive(Clone, Debug)]
pub struct StudyOptions {
    pub stations: Vec<Station>,
    pub boundary: Boundary1978,
    pub exposure: Exposure,
    /// Passive springs and dampers (default: the vehicle file's).
    pub springs: Option<Springs>,
    /// Active gains (default: the vehicle file's, or the LQR design).
    pub gains: Option<Gains>,
}

impl StudyOptions {
    /// The vehicle's stations, the 1 h reduced-comfort boundary (the one that fits
    /// both of the report's ISO statements, see RECONSTRUCTION.md).
    pub fn defaults(v: &Vehicle) -> StudyOptions {
        StudyOptions {
            stations: v.stations.clone(),
            boundary: Boundary1978::ReducedComfort,
            exposure: Exposure::H1,
            springs: None,
            gains: None,
        }
    }
}

/// Band rms at one seat, and how it compares with ISO 2631.
#[derive(Clone, Debug)]
pub struct SeatIso {
    pub station: Station,
    pub bands: Vec<Band>,
    /// Band rms (m/s²).
    pub band_rms_ms2: Vec<f64>,
    /// Σ band mean squares (g²), for the invariant check against the Lyapunov total.
    pub band_sum_g2: f64,
    pub comparison: iso2631::BandComparison,
    /// W_k-weighted rms (m/s²), ISO 2631-1:1997.
    pub weighted_rms_ms2: f64,
    pub comfort: &'static str,
}

/// The whole analysis of one suspension.
#[derive(Clone, Debug)]
pub struct Study {
    pub suspension: Suspension,
    pub system: System,
    pub eigenvalues: Vec<Complex<f64>>,
    pub modes: Vec<Mode>,
    pub outputs: Vec<Output>,
    /// rms of each output in its unit, or why there is none (unstable).
    pub rms: Result<Vec<f64>, String>,
    pub lyapunov_residual: Option<f64>,
    /// ISO comparisons of each seat (empty when unstable).
    pub iso: Vec<SeatIso>,
}

/// Assemble a suspension's system from the vehicle and the options.
pub fn system(v: &Vehicle, s: Suspension, opt: &StudyOptions) -> Result<System, NumericError> {
    Ok(match s {
        Suspension::Rigid => statespace::rigid(v),
        Suspension::Passive => {
            statespace::passive(v, &opt.springs.unwrap_or_else(|| Springs::of(v)))
        }
        Suspension::Active => statespace::active(v, &gains(v, opt)?),
        Suspension::Blind => statespace::blind(v, &gains(v, opt)?),
    })
}

fn gains(v: &Vehicle, opt: &StudyOptions) -> Result<Gains, NumericError> {
    match opt.gains {
        Some(g) => Ok(g),
        None => lqr::vehicle_gains(v),
    }
}

/// Run the study of one suspension.
pub fn study(v: &Vehicle, s: Suspension, opt: &StudyOptions) -> Result<Study, NumericError> {
    let sys = system(v, s, opt)?;
    let ev = eigenvalues(&sys.a)?;
    let md = sys.modes(v.flight.tau_dynamic_s)?;
    let outs = outputs(v, &sys, &opt.stations);
    let (rms_values, residual, iso) = match sys.covariance() {
        Ok((cov, res)) => {
            let values: Vec<f64> = outs.iter().map(|o| o.rms(&cov)).collect();
            let iso = seat_iso(v, &sys, &outs, opt)?;
            (Ok(values), Some(res), iso)
        }
        Err(e @ NumericError::Unstable { .. }) => (Err(e.to_string()), None, Vec::new()),
        Err(e) => return Err(e),
    };
    Ok(Study {
        suspension: s,
        system: sys,
        eigenvalues: ev,
        modes: md,
        outputs: outs,
        rms: rms_values,
        lyapunov_residual: residual,
        iso,
    })
}

fn seat_iso(
    v: &Vehicle,
    sys: &System,
    outs: &[Output],
    opt: &StudyOptions,
) -> Result<Vec<SeatIso>, NumericError> {
    let fr = sys.frequency_response(v.flight.tau_dynamic_s);
    let bands = third_octave_bands(BANDS_LO_HZ, BANDS_HI_HZ);
    let mut seats = Vec::new();
    for out in outs {
        let Quantity::Accel(station) = &out.quantity else {
            continue;
        };
        let ms = band_mean_squares(|f| out.psd(&fr, f), &bands)?;
        let band_rms_ms2: Vec<f64> = ms.iter().map(|m| m.sqrt() * G_MS2).collect();
        let comparison = iso2631::compare_bands(&bands, &band_rms_ms2, opt.boundary, opt.exposure);
        let weighted = iso2631::weighted_rms_ms2(
            |f| out.psd(&fr, f) * G_MS2 * G_MS2,
            Weighting::Wk,
            iso2631::WEIGHTED_LO_HZ,
            iso2631::WEIGHTED_HI_HZ,
        )?;
        seats.push(SeatIso {
            station: station.clone(),
            bands: bands.clone(),
            band_rms_ms2,
            band_sum_g2: ms.iter().sum(),
            comparison,
            weighted_rms_ms2: weighted,
            comfort: iso2631::comfort_reaction(weighted),
        });
    }
    Ok(seats)
}

impl Study {
    /// The rms of the output named `name` (e.g. `accel_g_cg`), if stable.
    pub fn rms_of(&self, name: &str) -> Option<f64> {
        let values = self.rms.as_ref().ok()?;
        self.outputs
            .iter()
            .position(|o| o.name == name)
            .map(|i| values[i])
    }

    /// Oscillatory modes, highest frequency first.
    pub fn oscillatory(&self) -> Vec<&Mode> {
        self.modes.iter().filter(|m| m.period_s.is_some()).collect()
    }
}

/// The optional extras of `analyze`: seat PSDs on a 61-point log grid over
/// 0.05–80 Hz and the free response from the report's initial state.
pub struct Extras {
    pub f_hz: Vec<f64>,
    /// (seat name, one-sided PSD in g²/Hz at each frequency).
    pub psd: Vec<(String, Vec<f64>)>,
    pub history: History,
}

pub fn study_extras(v: &Vehicle, s: &Study) -> Result<Extras, NumericError> {
    let tau = v.flight.tau_dynamic_s;
    let f_hz = log_grid(0.05, 80.0, 61);
    let fr = s.system.frequency_response(tau);
    let psd = s
        .outputs
        .iter()
        .filter(|o| matches!(o.quantity, Quantity::Accel(_)))
        .map(|o| {
            let name = o.name.trim_start_matches("accel_g_").to_string();
            (name, f_hz.iter().map(|&f| o.psd(&fr, f)).collect())
        })
        .collect();
    let x0 = report_initial_state(s.system.n(), 0.1, -1.0);
    let history = s.system.free_response(&x0, tau, 20.0, 200)?;
    Ok(Extras { f_hz, psd, history })
}
