//! The analyses of a model file's closed loop, on the CPU in f64: modes, the
//! rms of every output by the Lyapunov equation, the one-sided PSD, and for
//! acceleration outputs the one-third-octave bands against ISO 2631:1978 and
//! the ISO 2631-1:1997 W_k-weighted rms.
//!
//! This file exists so that `analyze --model` computes, for any model, what
//! `analyze` computes for TRACV, with the conventions of the other tools
//! (MATLAB `covar`/`lyap`, python-control `lyap`): A P + P Aᵀ + E Eᵀ = 0 on
//! the closed loop, rms_i = √(C P Cᵀ)_ii, one-sided PSD per Hz
//! G_i(f) = 2 T Σ_j |H_ij(j 2π f T)|² for a time unit of T seconds.
use nalgebra::{Complex, DMatrix};

use crate::analysis::iso2631::{self, BandComparison, Boundary1978, Exposure, Weighting};
use crate::analysis::octave::{band_mean_squares, third_octave_bands, Band};
use crate::analysis::spectra::log_grid;
use crate::analysis::transient::free_response;
use crate::lti::model::{acceleration_unit_ms2, ClosedLoop, Model};
use crate::numeric::eig::{eigenvalues, unstable};
use crate::numeric::lyapunov::covariance;
use crate::numeric::NumericError;

/// One mode as python-control's and MATLAB's `damp` give it: a real
/// eigenvalue, or a complex pair (listed once, by its eigenvalue with Im > 0).
#[derive(Clone, Debug, PartialEq)]
pub struct ModeInfo {
    /// The eigenvalue, 1/time_unit (Im ≥ 0).
    pub re: f64,
    pub im: f64,
    /// Natural frequency ω_n = |λ| in rad/s.
    pub natural_frequency_rad_s: f64,
    /// ω_n / 2π, Hz.
    pub natural_frequency_hz: f64,
    /// Damped frequency |Im λ| / 2π, Hz (0 for a real eigenvalue).
    pub damped_frequency_hz: f64,
    /// 2π/|Im λ| in seconds; `None` for a real eigenvalue.
    pub period_s: Option<f64>,
    /// ζ = −Re λ / |λ| (1 for a real negative eigenvalue, −1 for a real
    /// positive one, as `damp`; 0 for λ = 0, where `damp` has NaN).
    pub damping: f64,
}

/// An acceleration output against ISO 2631.
#[derive(Clone, Debug)]
pub struct OutputIso {
    pub output: usize,
    /// One-third-octave bands 1–80 Hz and their rms, m/s².
    pub bands: Vec<Band>,
    pub band_rms_ms2: Vec<f64>,
    pub comparison: BandComparison,
    /// ISO 2631-1:1997 W_k-weighted rms over 0.5–80 Hz, m/s².
    pub weighted_rms_ms2: f64,
}

/// Everything `analyze --model` reports.
#[derive(Clone, Debug)]
pub struct ModelAnalysis {
    pub closed: ClosedLoop,
    pub eigenvalues: Vec<Complex<f64>>,
    pub modes: Vec<ModeInfo>,
    /// rms of each output in its own unit; `None` without noises, or when the
    /// closed loop is unstable (see `unstable`).
    pub rms: Option<Vec<f64>>,
    pub lyapunov_residual: Option<f64>,
    /// Eigenvalues with Re λ ≥ 0.
    pub unstable: Vec<Complex<f64>>,
    pub iso: Vec<OutputIso>,
}

/// The modes of eigenvalues `ev` (1/time unit of `seconds_per_unit` s), in
/// their order, a conjugate pair once: an eigenvalue with Im < 0 is dropped
/// when its conjugate (to 1e-9 of its size, as `numeric::eig` pairs them) is
/// in the list.
pub fn modes(ev: &[Complex<f64>], seconds_per_unit: f64) -> Vec<ModeInfo> {
    let two_pi = 2.0 * std::f64::consts::PI;
    let paired = |z: &Complex<f64>| {
        ev.iter()
            .any(|w| w.im > 0.0 && (w - z.conj()).norm() <= 1e-9 * z.norm())
    };
    ev.iter()
        .filter(|z| !(z.im < 0.0 && paired(z)))
        .map(|z| {
            let wn = z.norm() / seconds_per_unit;
            let wd = z.im.abs() / seconds_per_unit;
            ModeInfo {
                re: z.re,
                im: z.im.abs(),
                natural_frequency_rad_s: wn,
                natural_frequency_hz: wn / two_pi,
                damped_frequency_hz: wd / two_pi,
                period_s: (z.im != 0.0).then(|| two_pi / wd),
                damping: if z.norm() > 0.0 {
                    -z.re / z.norm()
                } else {
                    0.0
                },
            }
        })
        .collect()
}

/// One-sided PSD per Hz of every output at `f_hz` (output unit²/Hz).
pub fn psd(cl: &ClosedLoop, seconds_per_unit: f64, f_hz: f64) -> Vec<f64> {
    let n = cl.a.nrows();
    let omega = 2.0 * std::f64::consts::PI * f_hz * seconds_per_unit;
    let m = DMatrix::<Complex<f64>>::from_fn(n, n, |i, j| {
        Complex::new(-cl.a[(i, j)], if i == j { omega } else { 0.0 })
    });
    let e = cl.e.map(|x| Complex::new(x, 0.0));
    let c = cl.c.map(|x| Complex::new(x, 0.0));
    match m.lu().solve(&e) {
        Some(x) => {
            let h = c * x;
            (0..h.nrows())
                .map(|i| {
                    2.0 * seconds_per_unit * h.row(i).iter().map(|z| z.norm_sqr()).sum::<f64>()
                })
                .collect()
        }
        None => vec![f64::INFINITY; cl.c.nrows()],
    }
}

/// Analyse `model` at parameter values `p`.
pub fn analyze(
    model: &Model,
    p: &[f64],
    boundary: Boundary1978,
    exposure: Exposure,
) -> Result<ModelAnalysis, NumericError> {
    let closed = model.closed_loop(p)?;
    let ev = eigenvalues(&closed.a)?;
    let bad = unstable(&ev);
    let mut out = ModelAnalysis {
        modes: modes(&ev, model.seconds_per_unit),
        eigenvalues: ev,
        rms: None,
        lyapunov_residual: None,
        unstable: bad,
        iso: Vec::new(),
        closed,
    };
    if !out.unstable.is_empty() || model.noises.is_empty() {
        return Ok(out);
    }
    let cl = &out.closed;
    let (x, res) = covariance(&cl.a, &cl.e)?;
    let y = &cl.c * &x * cl.c.transpose();
    out.rms = Some((0..y.nrows()).map(|i| y[(i, i)].max(0.0).sqrt()).collect());
    out.lyapunov_residual = Some(res);
    let bands = third_octave_bands(1.0, 80.0);
    for (i, unit) in model.output_units.iter().enumerate() {
        let Some(k) = acceleration_unit_ms2(unit) else {
            continue;
        };
        let g = |f: f64| k * k * psd(cl, model.seconds_per_unit, f)[i];
        let ms = band_mean_squares(g, &bands)?;
        let band_rms_ms2: Vec<f64> = ms.iter().map(|v| v.max(0.0).sqrt()).collect();
        let comparison = iso2631::compare_bands(&bands, &band_rms_ms2, boundary, exposure);
        let weighted_rms_ms2 = iso2631::weighted_rms_ms2(g, Weighting::Wk, 0.5, 80.0)?;
        out.iso.push(OutputIso {
            output: i,
            bands: bands.clone(),
            band_rms_ms2,
            comparison,
            weighted_rms_ms2,
        });
    }
    Ok(out)
}

/// `analyze --model --spectrum`: the one-sided PSD of every output
/// (unit²/Hz) on the frequency grid `analyze` uses for the vehicle, 61
/// log-spaced points from 0.05 to 80 Hz.
#[derive(Clone, Debug, PartialEq)]
pub struct Spectrum {
    pub f_hz: Vec<f64>,
    /// `psd[i][k]`: output `i` at `f_hz[k]`.
    pub psd: Vec<Vec<f64>>,
}

/// The PSD of every output of the closed loop on the 0.05–80 Hz grid.
pub fn spectrum(cl: &ClosedLoop, seconds_per_unit: f64) -> Spectrum {
    let f_hz = log_grid(0.05, 80.0, 61);
    let at_f: Vec<Vec<f64>> = f_hz.iter().map(|&f| psd(cl, seconds_per_unit, f)).collect();
    let psd = (0..cl.c.nrows())
        .map(|i| at_f.iter().map(|row| row[i]).collect())
        .collect();
    Spectrum { f_hz, psd }
}

/// `analyze --model --history`: the impulse response of every output to
/// each noise, x(0) = E e_j, ẋ = A x, y = C x, over five of the slowest
/// mode's time constants in 200 equal steps. For unit-intensity white noise
/// Σ_j ∫₀^∞ y_i(t)² dt is the output's variance, so these are the responses
/// the rms adds up.
#[derive(Clone, Debug, PartialEq)]
pub struct ImpulseResponses {
    /// Time in seconds (201 samples, from 0).
    pub t_s: Vec<f64>,
    /// `y[j][i][k]`: output `i` at `t_s[k]` after an impulse in noise `j`.
    pub y: Vec<Vec<Vec<f64>>>,
}

/// Samples of the impulse responses (`ImpulseResponses`).
pub const HISTORY_STEPS: usize = 200;

/// The impulse responses of a stable closed loop with eigenvalues `ev`.
pub fn impulse_responses(
    cl: &ClosedLoop,
    ev: &[Complex<f64>],
    seconds_per_unit: f64,
) -> Result<ImpulseResponses, NumericError> {
    let slowest_rate = ev.iter().map(|z| -z.re).fold(f64::INFINITY, f64::min);
    let duration_s = 5.0 * seconds_per_unit / slowest_rate;
    let mut t_s = Vec::new();
    let mut y = Vec::with_capacity(cl.e.ncols());
    for j in 0..cl.e.ncols() {
        let h = free_response(
            &cl.a,
            &cl.e.column(j).into_owned(),
            seconds_per_unit,
            duration_s,
            HISTORY_STEPS,
        )?;
        let outputs: Vec<Vec<f64>> = (0..cl.c.nrows())
            .map(|i| {
                h.x.iter()
                    .map(|x| cl.c.row(i).dot(&x.transpose()))
                    .collect()
            })
            .collect();
        t_s = h.t_s;
        y.push(outputs);
    }
    Ok(ImpulseResponses { t_s, y })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::quadrature::{integrate_log, integrate_to_infinity};

    /// x' = −a x + √(2a) σ w: variance σ² for any a, in any time unit; the
    /// one-sided PSD integrates to it.
    #[test]
    fn a_first_order_lag_has_its_closed_form_rms_and_psd() {
        for unit in ["s", "ms"] {
            let text = format!(
                "time_unit = \"{unit}\"\n[parameters]\na = 3.0\nsigma = 0.7\n[system]\nstates = [\"x\"]\nnoises = [\"w\"]\noutputs = [\"x\"]\nA = [[\"-a\"]]\nE = [[\"sqrt(2*a)*sigma\"]]\nC = [[1]]\n"
            );
            let m = Model::from_toml(&text, "lag.toml").unwrap();
            let r = analyze(&m, &m.nominal, Boundary1978::ReducedComfort, Exposure::H1).unwrap();
            let rms = r.rms.unwrap()[0];
            assert!((rms - 0.7).abs() < 1e-12, "{unit}: {rms}");
            let g = |f: f64| psd(&r.closed, m.seconds_per_unit, f)[0];
            let total = integrate_log(g, 1e-12, 1.0, 1e-10).unwrap()
                + integrate_to_infinity(g, 1.0, 1e-10).unwrap();
            assert!((total / 0.49 - 1.0).abs() < 1e-6, "{unit}: ∫G = {total}");
            assert_eq!(r.modes[0].damping, 1.0);
        }
    }
}
