//! Natural modes (report Tables I–III): period, frequency, damping ratio and
//! the heave/pitch mode ratio h̄_r/θ_r of each oscillatory mode, time constants
//! of the real ones. The eigenvalues and eigenvectors come from the crate's one
//! eigenvalue path, [`crate::numeric::eig`].
use nalgebra::DMatrix;

use crate::numeric::eig::{eigenvalues, eigenvector};
use crate::numeric::NumericError;

/// One natural mode.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Mode {
    /// Eigenvalue in 1/τ_D (for a pair, the one with Im > 0).
    pub re: f64,
    pub im: f64,
    /// Real-time period 2π τ_D / Im λ (s), oscillatory modes only.
    pub period_s: Option<f64>,
    /// Frequency Im λ / (2π τ_D) (Hz), oscillatory modes only.
    pub frequency_hz: Option<f64>,
    /// Damping ratio −Re λ / |λ|.
    pub damping: f64,
    /// Time constant −τ_D / Re λ (s), real modes only.
    pub time_constant_s: Option<f64>,
    /// |v_i/v_j| of the eigenvector for the `shape` states (i, j) asked for
    /// (TRACV: h̄_r/θ_r), oscillatory modes only.
    pub ratio_mag: Option<f64>,
    /// Phase of v_i/v_j in degrees, oscillatory modes only.
    pub ratio_deg: Option<f64>,
}

/// The modes of ẋ = A x, oscillatory first (by descending frequency), then
/// real modes; `tau_d` is the time unit in seconds; `shape` = (i, j) gives
/// each oscillatory mode the eigenvector ratio v_i/v_j.
pub fn modes(
    a: &DMatrix<f64>,
    tau_d: f64,
    shape: Option<(usize, usize)>,
) -> Result<Vec<Mode>, NumericError> {
    let ev = eigenvalues(a)?;
    let scale = a.norm().max(1.0);
    let mut out = Vec::new();
    for &z in &ev {
        let oscillatory = z.im.abs() > 1e-9 * scale;
        if oscillatory && z.im < 0.0 {
            continue; // the conjugate is listed
        }
        let damping = -z.re / z.norm();
        if oscillatory {
            let ratio = match shape {
                Some((i, j)) => {
                    let v = eigenvector(a, z)?;
                    Some(v[i] / v[j])
                }
                None => None,
            };
            out.push(Mode {
                re: z.re,
                im: z.im,
                period_s: Some(2.0 * std::f64::consts::PI * tau_d / z.im),
                frequency_hz: Some(z.im / (2.0 * std::f64::consts::PI * tau_d)),
                damping,
                time_constant_s: None,
                ratio_mag: ratio.map(|r| r.norm()),
                ratio_deg: ratio.map(|r| r.arg().to_degrees()),
            });
        } else {
            out.push(Mode {
                re: z.re,
                im: 0.0,
                period_s: None,
                frequency_hz: None,
                damping: if z.re == 0.0 { 0.0 } else { -z.re.signum() },
                time_constant_s: (z.re != 0.0).then(|| -tau_d / z.re),
                ratio_mag: None,
                ratio_deg: None,
            });
        }
    }
    Ok(out)
}
