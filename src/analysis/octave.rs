//! One-third-octave bands (IEC 61260-1, base 10) and band mean squares.
//!
//! The 1977 report judges ride quality by the rms acceleration in each
//! one-third-octave band against the ISO 2631 boundaries, so the bands must
//! be the standard ones: centre f_c = 10^(n/10) Hz, edges f_c·10^(∓1/20),
//! labelled with the nominal preferred numbers (1, 1.25, 1.6, … 80 Hz).
//!
//! Convention: PSDs here are **one-sided, per Hz** (G(f), with
//! ∫_0^∞ G df = mean square). A band's mean square is ∫_{f_lo}^{f_hi} G df
//! and its rms the square root. A one-sided angular-frequency PSD Φ(ω)
//! converts as G(f) = 2π·Φ(2πf).

use crate::numeric::quadrature::{integrate_log, QuadratureError};

/// Nominal mid-band mantissas of one decade (IEC 61260-1 Annex E).
const NOMINAL_MANTISSA: [f64; 10] = [1.0, 1.25, 1.6, 2.0, 2.5, 3.15, 4.0, 5.0, 6.3, 8.0];

/// Relative tolerance of band integrals.
const BAND_REL_TOL: f64 = 1e-9;

/// One base-10 one-third-octave band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Band number n (0 ↔ 1 Hz, 10 ↔ 10 Hz, −10 ↔ 0.1 Hz).
    pub index: i32,
    /// Exact centre 10^(n/10), Hz.
    pub centre_hz: f64,
    /// Nominal (labelled) centre, Hz, e.g. 3.15 for 10^0.5 = 3.162.
    pub nominal_hz: f64,
    /// Lower edge f_c·10^(−1/20), Hz.
    pub lo_hz: f64,
    /// Upper edge f_c·10^(+1/20), Hz.
    pub hi_hz: f64,
}

impl Band {
    /// The band with number `n`: f_c = 10^(n/10) Hz, edges f_c·10^(∓1/20).
    ///
    /// Edges are computed as 10^((2n ∓ 1)/20) directly, so the upper edge of
    /// band n and the lower edge of band n+1 are the same number.
    pub fn from_index(n: i32) -> Band {
        let n_f = f64::from(n);
        Band {
            index: n,
            centre_hz: 10f64.powf(n_f / 10.0),
            nominal_hz: nominal_centre_hz(n),
            lo_hz: 10f64.powf((2.0 * n_f - 1.0) / 20.0),
            hi_hz: 10f64.powf((2.0 * n_f + 1.0) / 20.0),
        }
    }
}

/// Nominal centre frequency of band `n`, Hz: mantissa (1, 1.25, 1.6, 2, 2.5,
/// 3.15, 4, 5, 6.3, 8) × 10^⌊n/10⌋.
pub fn nominal_centre_hz(n: i32) -> f64 {
    let decade = n.div_euclid(10);
    let mantissa = NOMINAL_MANTISSA[n.rem_euclid(10) as usize];
    if decade >= 0 {
        mantissa * 10f64.powi(decade)
    } else {
        // Divide rather than multiply by 10^-k so 1.25/10 is exactly 0.125.
        mantissa / 10f64.powi(-decade)
    }
}

/// Band number nearest to a frequency: n = round(10·log10 f). `None` for a
/// non-positive or non-finite frequency.
pub fn band_index(f_hz: f64) -> Option<i32> {
    if !(f_hz.is_finite() && f_hz > 0.0) {
        return None;
    }
    let n = (10.0 * f_hz.log10()).round();
    // |n| ≤ 3080 for any positive finite f64, so the cast is exact.
    Some(n as i32)
}

/// The bands from the one nearest `first_centre_hz` to the one nearest
/// `last_centre_hz`, inclusive. Nominal centres are rounded to the nearest
/// band number (0.1 → n = −10, 80 → n = 19, whose exact centre is 79.43 Hz).
///
/// Returns an empty list if either frequency is non-positive or not finite,
/// or if the first lies above the last.
pub fn third_octave_bands(first_centre_hz: f64, last_centre_hz: f64) -> Vec<Band> {
    match (band_index(first_centre_hz), band_index(last_centre_hz)) {
        (Some(a), Some(b)) if a <= b => (a..=b).map(Band::from_index).collect(),
        _ => Vec::new(),
    }
}

/// Mean square in each band: ∫_{f_lo}^{f_hi} G(f) df, with `psd` a
/// one-sided PSD per Hz (units u²/Hz → band mean square in u²).
///
/// Integrated with [`integrate_log`] to relative tolerance 1e-9.
///
/// # Errors
/// The first band whose integral fails (non-finite PSD value, tolerance
/// not met) ends the computation with that [`QuadratureError`].
pub fn band_mean_squares(
    psd: impl Fn(f64) -> f64,
    bands: &[Band],
) -> Result<Vec<f64>, QuadratureError> {
    bands
        .iter()
        .map(|b| integrate_log(&psd, b.lo_hz, b.hi_hz, BAND_REL_TOL))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::numeric::quadrature::integrate;

    #[test]
    fn point_one_to_eighty_hz_is_thirty_bands() {
        let bands = third_octave_bands(0.1, 80.0);
        assert_eq!(bands.len(), 30);
        assert_eq!(bands[0].index, -10);
        assert_eq!(bands[29].index, 19);
        assert!((bands[29].centre_hz - 79.432_823_472_428_15).abs() < 1e-9);
        assert_eq!(bands[10].centre_hz, 1.0);
        // ISO 2631 range 1–80 Hz: 20 bands.
        assert_eq!(third_octave_bands(1.0, 80.0).len(), 20);
    }

    #[test]
    fn nominal_labels() {
        let want = [
            0.1, 0.125, 0.16, 0.2, 0.25, 0.315, 0.4, 0.5, 0.63, 0.8, 1.0, 1.25, 1.6, 2.0, 2.5,
            3.15, 4.0, 5.0, 6.3, 8.0, 10.0, 12.5, 16.0, 20.0, 25.0, 31.5, 40.0, 50.0, 63.0, 80.0,
        ];
        let bands = third_octave_bands(0.1, 80.0);
        for (b, w) in bands.iter().zip(want) {
            assert!(
                (b.nominal_hz - w).abs() <= 1e-12 * w,
                "{} vs {w}",
                b.nominal_hz
            );
            // Nominal labels stay within 2 % of the exact centre.
            assert!((b.nominal_hz / b.centre_hz - 1.0).abs() < 0.02);
        }
    }

    #[test]
    fn edges_are_contiguous_and_third_octave_wide() {
        let bands = third_octave_bands(0.1, 80.0);
        for pair in bands.windows(2) {
            assert_eq!(pair[0].hi_hz, pair[1].lo_hz);
        }
        for b in &bands {
            // hi/lo = 10^(1/10); centre is the geometric mean of the edges.
            assert!((b.hi_hz / b.lo_hz - 10f64.powf(0.1)).abs() < 1e-13);
            assert!(((b.lo_hz * b.hi_hz).sqrt() / b.centre_hz - 1.0).abs() < 1e-14);
        }
        // 1 Hz band: 0.8913 … 1.1220 Hz.
        let one = Band::from_index(0);
        assert!((one.lo_hz - 0.891_250_938_133_745_5).abs() < 1e-14);
        assert!((one.hi_hz - 1.122_018_454_301_963_3).abs() < 1e-14);
    }

    #[test]
    fn nearest_band_rounding_and_bad_input() {
        assert_eq!(band_index(3.15), Some(5));
        assert_eq!(band_index(0.125), Some(-9));
        assert_eq!(band_index(0.0), None);
        assert_eq!(band_index(f64::NAN), None);
        assert!(third_octave_bands(80.0, 1.0).is_empty());
        assert!(third_octave_bands(-1.0, 1.0).is_empty());
        assert_eq!(third_octave_bands(4.0, 4.0).len(), 1);
    }

    #[test]
    fn flat_psd_band_mean_square_is_bandwidth() {
        // G = 2 u²/Hz: band mean square = 2·(hi − lo).
        let bands = third_octave_bands(1.0, 10.0);
        let ms = band_mean_squares(|_| 2.0, &bands).unwrap();
        for (b, m) in bands.iter().zip(ms) {
            let want = 2.0 * (b.hi_hz - b.lo_hz);
            assert!((m - want).abs() < 1e-12 * want);
        }
    }

    #[test]
    fn bands_sum_to_the_direct_integral() {
        // A resonant one-sided PSD: oscillator at 1.7 Hz, ζ = 0.05, plus a
        // second mode at 11 Hz, ζ = 0.1.
        let mode = |f: f64, fn_: f64, z: f64| {
            let r = f / fn_;
            1.0 / ((1.0 - r * r).powi(2) + (2.0 * z * r).powi(2))
        };
        let psd = |f: f64| 0.01 * mode(f, 1.7, 0.05) + 0.003 * mode(f, 11.0, 0.1);
        let bands = third_octave_bands(0.1, 80.0);
        let ms = band_mean_squares(psd, &bands).unwrap();
        let sum: f64 = ms.iter().sum();
        let direct = integrate(psd, bands[0].lo_hz, bands[29].hi_hz, 1e-12).unwrap();
        assert!((sum - direct).abs() < 1e-8 * direct, "{sum} vs {direct}");
        // And nearly all the mean square of the whole spectrum: π fn/(4ζ)·c
        // per mode (one-sided in Hz) minus what lies outside 0.089–89 Hz.
        let total = 0.01 * std::f64::consts::PI * 1.7 / (4.0 * 0.05)
            + 0.003 * std::f64::consts::PI * 11.0 / (4.0 * 0.1);
        assert!((sum / total - 1.0).abs() < 0.01, "{sum} vs {total}");
        // The band holding the 1.7 Hz peak (nominal 1.6 Hz) is the largest.
        let worst = ms
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, _)| i)
            .unwrap();
        assert_eq!(bands[worst].nominal_hz, 1.6);
    }

    #[test]
    fn nan_psd_is_an_error() {
        let bands = third_octave_bands(1.0, 2.0);
        assert!(band_mean_squares(|_| f64::NAN, &bands).is_err());
    }
}
