//! ISO 2631 ride criteria for vertical whole-body vibration.
//!
//! The 1977 report compares one-third-octave rms vertical acceleration with
//! "the vertical ISO specification", ISO 2631:1978: boundaries for fatigue-
//! decreased proficiency (FDP), the exposure limit (2 × FDP) and reduced
//! comfort (FDP / 3.15), each a function of band centre frequency and daily
//! exposure time. The current standard, ISO 2631-1:1997, instead judges one
//! frequency-weighted overall rms a_w with the weightings W_k (vertical,
//! seated) or W_d (horizontal), whose filter definitions come from ISO 8041.
//! Both are here so the report can be reproduced and modern numbers quoted.
//!
//! The 1978 levels are kept in one table, [`FDP_FLAT_MS2`], so they can be
//! corrected against a printed copy of the standard in one place.

use std::fmt;
use std::str::FromStr;

use nalgebra::Complex;
use thiserror::Error;

use crate::analysis::octave::Band;
use crate::numeric::quadrature::{integrate, integrate_log, QuadratureError};

/// Standard gravity, m/s² (to convert accelerations given in g).
pub const G_MS2: f64 = 9.80665;

/// Lowest band centre the 1978 boundaries are defined for, Hz.
pub const BOUNDARY_F_MIN_HZ: f64 = 1.0;
/// Highest band centre the 1978 boundaries are defined for, Hz.
pub const BOUNDARY_F_MAX_HZ: f64 = 80.0;

/// Parse errors for the names used on the command line and in files.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum Iso2631Error {
    /// An exposure time not in the 1978 table.
    #[error("unknown exposure time {given:?}; valid: {valid}")]
    UnknownExposure {
        /// What was given.
        given: String,
        /// The accepted spellings, comma separated.
        valid: String,
    },
    /// A boundary name not recognised.
    #[error("unknown ISO 2631 boundary {given:?}; valid: {valid}")]
    UnknownBoundary {
        /// What was given.
        given: String,
        /// The accepted names, comma separated.
        valid: String,
    },
    /// A weighting name not recognised.
    #[error("unknown frequency weighting {given:?}; valid: wk, wd")]
    UnknownWeighting {
        /// What was given.
        given: String,
    },
}

/// Daily exposure times tabulated in ISO 2631:1978.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Exposure {
    /// 24 hours.
    H24,
    /// 16 hours.
    H16,
    /// 8 hours.
    H8,
    /// 4 hours.
    H4,
    /// 2.5 hours.
    H2_5,
    /// 1 hour.
    H1,
    /// 25 minutes.
    Min25,
    /// 16 minutes.
    Min16,
    /// 1 minute.
    Min1,
}

/// Integration range of the 1997 weighted rms (ISO 2631-1: 0.5–80 Hz).
pub const WEIGHTED_LO_HZ: f64 = 0.5;
pub const WEIGHTED_HI_HZ: f64 = 80.0;

/// ISO 2631:1978 vertical (a_z) fatigue-decreased proficiency boundary:
/// the flat level a_48 (rms, m/s², 4–8 Hz) for each exposure time.
///
/// The one place the 1978 numbers live. The 8 h, 1 h and 1 min levels are
/// corroborated by more than one source; the others are as commonly
/// tabulated (see `reference/ISO2631.md`).
pub const FDP_FLAT_MS2: [(Exposure, f64); 9] = [
    (Exposure::H24, 0.14),
    (Exposure::H16, 0.212),
    (Exposure::H8, 0.315),
    (Exposure::H4, 0.53),
    (Exposure::H2_5, 0.71),
    (Exposure::H1, 1.18),
    (Exposure::Min25, 1.8),
    (Exposure::Min16, 2.12),
    (Exposure::Min1, 2.8),
];

/// Exposure limit = this × FDP.
pub const EXPOSURE_LIMIT_FACTOR: f64 = 2.0;
/// Reduced comfort = FDP / this.
pub const REDUCED_COMFORT_DIVISOR: f64 = 3.15;

impl Exposure {
    /// All tabulated exposures, longest first.
    pub const ALL: [Exposure; 9] = [
        Exposure::H24,
        Exposure::H16,
        Exposure::H8,
        Exposure::H4,
        Exposure::H2_5,
        Exposure::H1,
        Exposure::Min25,
        Exposure::Min16,
        Exposure::Min1,
    ];

    /// Canonical spelling: "24h", "2.5h", "25min", …
    pub fn name(self) -> &'static str {
        match self {
            Exposure::H24 => "24h",
            Exposure::H16 => "16h",
            Exposure::H8 => "8h",
            Exposure::H4 => "4h",
            Exposure::H2_5 => "2.5h",
            Exposure::H1 => "1h",
            Exposure::Min25 => "25min",
            Exposure::Min16 => "16min",
            Exposure::Min1 => "1min",
        }
    }

    /// Exposure duration in minutes.
    pub fn minutes(self) -> f64 {
        match self {
            Exposure::H24 => 1440.0,
            Exposure::H16 => 960.0,
            Exposure::H8 => 480.0,
            Exposure::H4 => 240.0,
            Exposure::H2_5 => 150.0,
            Exposure::H1 => 60.0,
            Exposure::Min25 => 25.0,
            Exposure::Min16 => 16.0,
            Exposure::Min1 => 1.0,
        }
    }

    /// FDP flat level a_48 (m/s² rms) from [`FDP_FLAT_MS2`].
    pub fn fdp_flat_ms2(self) -> f64 {
        FDP_FLAT_MS2
            .iter()
            .find(|(e, _)| *e == self)
            .map_or(f64::NAN, |(_, a)| *a)
    }

    fn valid_list() -> String {
        Exposure::ALL.map(Exposure::name).join(", ")
    }
}

impl fmt::Display for Exposure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Exposure {
    type Err = Iso2631Error;

    /// Accepts the canonical names, case-insensitively and ignoring spaces
    /// ("8h", "8 h", "2.5h", "25min", "1 min"); also "h"/"min" spelled
    /// "hr"/"hours"/"m"/"minutes".
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let compact: String = s
            .chars()
            .filter(|c| !c.is_whitespace())
            .collect::<String>()
            .to_ascii_lowercase();
        let split = compact
            .find(|c: char| c.is_ascii_alphabetic())
            .unwrap_or(compact.len());
        let (number, unit) = compact.split_at(split);
        let unit = match unit {
            "h" | "hr" | "hrs" | "hour" | "hours" => "h",
            "min" | "mins" | "m" | "minute" | "minutes" => "min",
            _ => "?",
        };
        let canonical = format!("{number}{unit}");
        Exposure::ALL
            .into_iter()
            .find(|e| e.name() == canonical)
            .ok_or_else(|| Iso2631Error::UnknownExposure {
                given: s.to_string(),
                valid: Exposure::valid_list(),
            })
    }
}

/// The three ISO 2631:1978 boundaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Boundary1978 {
    /// Fatigue-decreased proficiency.
    FatigueDecreasedProficiency,
    /// Exposure limit, 2 × FDP.
    ExposureLimit,
    /// Reduced comfort, FDP / 3.15.
    ReducedComfort,
}

impl Boundary1978 {
    /// All boundaries.
    pub const ALL: [Boundary1978; 3] = [
        Boundary1978::FatigueDecreasedProficiency,
        Boundary1978::ExposureLimit,
        Boundary1978::ReducedComfort,
    ];

    /// Short name: "fdp", "exposure-limit", "reduced-comfort".
    pub fn name(self) -> &'static str {
        match self {
            Boundary1978::FatigueDecreasedProficiency => "fdp",
            Boundary1978::ExposureLimit => "exposure-limit",
            Boundary1978::ReducedComfort => "reduced-comfort",
        }
    }

    /// Factor relative to the FDP boundary (1, 2, 1/3.15).
    pub fn factor(self) -> f64 {
        match self {
            Boundary1978::FatigueDecreasedProficiency => 1.0,
            Boundary1978::ExposureLimit => EXPOSURE_LIMIT_FACTOR,
            Boundary1978::ReducedComfort => 1.0 / REDUCED_COMFORT_DIVISOR,
        }
    }
}

impl fmt::Display for Boundary1978 {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Boundary1978 {
    type Err = Iso2631Error;

    /// Accepts "fdp", "exposure-limit", "reduced-comfort" (case-insensitive,
    /// `_` or space for `-`), and the long form "fatigue-decreased-proficiency".
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let key = s.trim().to_ascii_lowercase().replace(['_', ' '], "-");
        match key.as_str() {
            "fdp" | "fatigue-decreased-proficiency" => {
                Ok(Boundary1978::FatigueDecreasedProficiency)
            }
            "exposure-limit" | "el" => Ok(Boundary1978::ExposureLimit),
            "reduced-comfort" | "rc" => Ok(Boundary1978::ReducedComfort),
            _ => Err(Iso2631Error::UnknownBoundary {
                given: s.to_string(),
                valid: Boundary1978::ALL.map(Boundary1978::name).join(", "),
            }),
        }
    }
}

/// ISO 2631:1978 vertical boundary, rms acceleration in m/s² at band
/// centre frequency `f_hz`:
///
/// ```text
/// a(f) = k · a_48 · (4/f)^½   1 ≤ f < 4 Hz
/// a(f) = k · a_48             4 ≤ f ≤ 8 Hz
/// a(f) = k · a_48 · f/8       8 < f ≤ 80 Hz
/// ```
///
/// with a_48 the FDP level for the exposure ([`FDP_FLAT_MS2`]) and k = 1
/// (FDP), 2 (exposure limit) or 1/3.15 (reduced comfort). `None` outside
/// 1–80 Hz or for NaN. The curve is the exact one; the printed standard
/// rounds it to preferred numbers (within about 2 %).
pub fn boundary_ms2(boundary: Boundary1978, exposure: Exposure, f_hz: f64) -> Option<f64> {
    if !(BOUNDARY_F_MIN_HZ..=BOUNDARY_F_MAX_HZ).contains(&f_hz) {
        return None;
    }
    let flat = boundary.factor() * exposure.fdp_flat_ms2();
    let shape = if f_hz < 4.0 {
        (4.0 / f_hz).sqrt()
    } else if f_hz <= 8.0 {
        1.0
    } else {
        f_hz / 8.0
    };
    Some(flat * shape)
}

/// Band rms compared with a 1978 boundary.
#[derive(Debug, Clone, PartialEq)]
pub struct BandComparison {
    /// rms / boundary for each band (same order as the bands); `None` where
    /// the band centre is outside 1–80 Hz or the rms is missing/not finite.
    pub ratios: Vec<Option<f64>>,
    /// Index of the band with the largest ratio.
    pub worst_band: Option<usize>,
    /// That ratio (> 1 means the boundary is exceeded).
    pub worst_ratio: Option<f64>,
}

/// Ratio of each band's rms (m/s²) to the boundary at the band's **exact**
/// centre 10^(n/10) Hz (not the nominal label: the 80 Hz band is evaluated at
/// 79.43 Hz, the 3.15 Hz band at 3.162 Hz), and the worst band.
///
/// Bands without a matching rms entry (if `band_rms_ms2` is shorter), with a
/// non-finite or negative rms, or with a centre outside 1–80 Hz get `None`.
pub fn compare_bands(
    bands: &[Band],
    band_rms_ms2: &[f64],
    boundary: Boundary1978,
    exposure: Exposure,
) -> BandComparison {
    let ratios: Vec<Option<f64>> = bands
        .iter()
        .enumerate()
        .map(|(i, band)| {
            let rms = *band_rms_ms2.get(i)?;
            if !(rms.is_finite() && rms >= 0.0) {
                return None;
            }
            boundary_ms2(boundary, exposure, band.centre_hz).map(|limit| rms / limit)
        })
        .collect();
    let worst = ratios
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.map(|r| (i, r)))
        .max_by(|a, b| a.1.total_cmp(&b.1));
    BandComparison {
        worst_band: worst.map(|w| w.0),
        worst_ratio: worst.map(|w| w.1),
        ratios,
    }
}

/// ISO 2631-1:1997 frequency weightings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Weighting {
    /// W_k: vertical (z), seated, standing and recumbent.
    Wk,
    /// W_d: horizontal (x, y).
    Wd,
}

impl fmt::Display for Weighting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Weighting::Wk => "wk",
            Weighting::Wd => "wd",
        })
    }
}

impl FromStr for Weighting {
    type Err = Iso2631Error;

    /// "wk"/"Wk"/"W_k" or "wd"/"Wd"/"W_d".
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().replace('_', "").as_str() {
            "wk" => Ok(Weighting::Wk),
            "wd" => Ok(Weighting::Wd),
            _ => Err(Iso2631Error::UnknownWeighting {
                given: s.to_string(),
            }),
        }
    }
}

/// Filter corner frequencies (Hz) and quality factors of one weighting.
/// `None` for f5/f6 means the step stage is absent (H_s = 1).
struct WeightingParams {
    f1: f64,
    f2: f64,
    f3: f64,
    f4: f64,
    q4: f64,
    step: Option<(f64, f64, f64, f64)>, // (f5, q5, f6, q6)
}

const WK: WeightingParams = WeightingParams {
    f1: 0.4,
    f2: 100.0,
    f3: 12.5,
    f4: 12.5,
    q4: 0.63,
    step: Some((2.37, 0.91, 3.35, 0.91)),
};

const WD: WeightingParams = WeightingParams {
    f1: 0.4,
    f2: 100.0,
    f3: 2.0,
    f4: 2.0,
    q4: 0.63,
    step: None,
};

/// Complex weighting W(j2πf) = H_h·H_l·H_t·H_s (ISO 2631-1:1997 Table 3,
/// ISO 8041), dimensionless, with s = j2πf and ω_i = 2πf_i:
///
/// ```text
/// H_h = 1 / (1 + √2·ω1/s + (ω1/s)²)                         band limit, high pass
/// H_l = 1 / (1 + √2·s/ω2 + (s/ω2)²)                         band limit, low pass
/// H_t = (1 + s/ω3) / (1 + s/(Q4·ω4) + (s/ω4)²)              a–v transition
/// H_s = (ω5/ω6)²·(1 + s/(Q5·ω5) + (s/ω5)²)/(1 + s/(Q6·ω6) + (s/ω6)²)  step
/// ```
///
/// H_h is evaluated as s²/(s² + √2·ω1·s + ω1²), so W(0) = 0 without a
/// division by zero. W(−f) = conj W(f). NaN in gives NaN out.
pub fn weighting(w: Weighting, f_hz: f64) -> Complex<f64> {
    let p = match w {
        Weighting::Wk => &WK,
        Weighting::Wd => &WD,
    };
    let two_pi = std::f64::consts::TAU;
    let s = Complex::new(0.0, two_pi * f_hz);
    let one = Complex::new(1.0, 0.0);
    let (w1, w2, w3, w4) = (two_pi * p.f1, two_pi * p.f2, two_pi * p.f3, two_pi * p.f4);
    let sqrt2 = std::f64::consts::SQRT_2;
    let h_h = s * s / (s * s + s * (sqrt2 * w1) + w1 * w1);
    let h_l = Complex::new(w2 * w2, 0.0) / (s * s + s * (sqrt2 * w2) + w2 * w2);
    let h_t = (one + s / w3) / (one + s / (p.q4 * w4) + (s / w4) * (s / w4));
    let h_s = match p.step {
        Some((f5, q5, f6, q6)) => {
            let (w5, w6) = (two_pi * f5, two_pi * f6);
            let num = one + s / (q5 * w5) + (s / w5) * (s / w5);
            let den = one + s / (q6 * w6) + (s / w6) * (s / w6);
            num / den * ((w5 / w6) * (w5 / w6))
        }
        None => one,
    };
    h_h * h_l * h_t * h_s
}

/// The weighting as four biquads in s, [n0, n1, n2, d0, d1, d2] each:
/// (n0 + n1 s + n2 s²)/(d0 + d1 s + d2 s²), whose product at s = j2πf is
/// [`weighting`] (H_h, H_l, H_t, H_s in that order; H_s = 1 for W_d). The
/// kernels evaluate W from these (only + − × ÷), and their denominators give
/// the poles the ride quadrature places nodes around.
pub fn biquads(w: Weighting) -> Vec<[f64; 6]> {
    let p = match w {
        Weighting::Wk => &WK,
        Weighting::Wd => &WD,
    };
    let two_pi = std::f64::consts::TAU;
    let sqrt2 = std::f64::consts::SQRT_2;
    let (w1, w2, w3, w4) = (two_pi * p.f1, two_pi * p.f2, two_pi * p.f3, two_pi * p.f4);
    let mut q = vec![
        [0.0, 0.0, 1.0, w1 * w1, sqrt2 * w1, 1.0],
        [w2 * w2, 0.0, 0.0, w2 * w2, sqrt2 * w2, 1.0],
        [1.0, 1.0 / w3, 0.0, 1.0, 1.0 / (p.q4 * w4), 1.0 / (w4 * w4)],
    ];
    if let Some((f5, q5, f6, q6)) = p.step {
        let (w5, w6) = (two_pi * f5, two_pi * f6);
        let g = (w5 / w6) * (w5 / w6);
        q.push([
            g,
            g / (q5 * w5),
            g / (w5 * w5),
            1.0,
            1.0 / (q6 * w6),
            1.0 / (w6 * w6),
        ]);
    }
    q
}

/// |W(j2πf)|, dimensionless (see [`weighting`]).
pub fn weighting_magnitude(w: Weighting, f_hz: f64) -> f64 {
    weighting(w, f_hz).norm()
}

/// Frequency-weighted rms acceleration (m/s²), ISO 2631-1:1997 eq. (1) in
/// the frequency domain: a_w = √( ∫_{f_lo}^{f_hi} |W(f)|²·G(f) df ), with
/// `psd_ms2` a one-sided acceleration PSD in (m/s²)²/Hz and bounds in Hz.
///
/// Integrated to relative tolerance 1e-9, in log frequency when f_lo > 0.
/// The standard's band limits are 0.5–80 Hz (W_k includes its own band
/// limiting filters, so a wider range changes little).
///
/// # Errors
/// Quadrature failures; [`QuadratureError::InvalidInput`] for f_lo < 0,
/// f_lo > f_hi, non-finite bounds, or a PSD that integrates to a negative
/// mean square.
pub fn weighted_rms_ms2(
    psd_ms2: impl Fn(f64) -> f64,
    w: Weighting,
    f_lo: f64,
    f_hi: f64,
) -> Result<f64, QuadratureError> {
    if !(f_lo.is_finite() && f_hi.is_finite() && f_lo >= 0.0 && f_lo <= f_hi) {
        return Err(QuadratureError::InvalidInput(format!(
            "weighted rms needs 0 ≤ f_lo ≤ f_hi < ∞, got [{f_lo}, {f_hi}] Hz"
        )));
    }
    let integrand = |f: f64| weighting(w, f).norm_sqr() * psd_ms2(f);
    let ms = if f_lo > 0.0 {
        integrate_log(integrand, f_lo, f_hi, 1e-9)?
    } else {
        integrate(integrand, f_lo, f_hi, 1e-9)?
    };
    if ms < 0.0 {
        return Err(QuadratureError::InvalidInput(format!(
            "PSD integrates to a negative mean square ({ms:e})"
        )));
    }
    Ok(ms.sqrt())
}

/// ISO 2631-1:1997 Annex C comfort categories, (lower, upper) m/s², in
/// order. The first is "< 0.315", the last "> 2"; the others are closed
/// ranges. They overlap on purpose.
const COMFORT: [(f64, f64, &str); 6] = [
    (f64::NEG_INFINITY, 0.315, "not uncomfortable"),
    (0.315, 0.63, "a little uncomfortable"),
    (0.5, 1.0, "fairly uncomfortable"),
    (0.8, 1.6, "uncomfortable"),
    (1.25, 2.5, "very uncomfortable"),
    (2.0, f64::INFINITY, "extremely uncomfortable"),
];

/// `COMFORT[i].2 + " / " + COMFORT[i+1].2`: the text for a value in the
/// overlap of two neighbouring categories (checked by a test).
const COMFORT_PAIRS: [&str; 5] = [
    "not uncomfortable / a little uncomfortable",
    "a little uncomfortable / fairly uncomfortable",
    "fairly uncomfortable / uncomfortable",
    "uncomfortable / very uncomfortable",
    "very uncomfortable / extremely uncomfortable",
];

/// Likely reaction of passengers to a weighted rms a_w (m/s²), ISO 2631-1
/// Annex C: < 0.315 not uncomfortable; 0.315–0.63 a little uncomfortable;
/// 0.5–1 fairly uncomfortable; 0.8–1.6 uncomfortable; 1.25–2.5 very
/// uncomfortable; > 2 extremely uncomfortable.
///
/// In an overlap both names are returned, "fairly uncomfortable /
/// uncomfortable" for 0.9. Bounds are inclusive except the strict "< 0.315"
/// and "> 2". Negative or NaN input gives "invalid acceleration".
pub fn comfort_reaction(a_w_ms2: f64) -> &'static str {
    if a_w_ms2.is_nan() || a_w_ms2 < 0.0 {
        return "invalid acceleration";
    }
    let matches = |i: usize| {
        let (lo, hi, _) = COMFORT[i];
        match i {
            0 => a_w_ms2 < hi,
            5 => a_w_ms2 > lo,
            _ => a_w_ms2 >= lo && a_w_ms2 <= hi,
        }
    };
    let hits: Vec<usize> = (0..COMFORT.len()).filter(|&i| matches(i)).collect();
    match hits.as_slice() {
        [i] => COMFORT[*i].2,
        [i, j] if *j == *i + 1 => COMFORT_PAIRS[*i],
        // Unreachable with the table above (every a ≥ 0 is in one or two
        // neighbouring ranges); kept total rather than panicking.
        _ => "unclassified",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::octave::third_octave_bands;

    #[test]
    fn wk_check_values() {
        // ISO2631.md / ISO 8041-1 Annex B, printed digits.
        let cases = [(1.0, 0.4825, 4), (6.31, 1.054, 3), (80.0, 0.1324, 4)];
        for (f, want, digits) in cases {
            let got = weighting_magnitude(Weighting::Wk, f);
            let tol = 0.5 * 10f64.powi(-digits);
            assert!((got - want).abs() <= tol, "f={f}: {got} vs {want}");
        }
        // Annex B at exact band centres 10^(n/10).
        let annex_b = [
            (-3, 0.4188, 4),
            (0, 0.4825, 4),
            (3, 0.5308, 4),
            (6, 0.9648, 4),
            (9, 1.037, 3),
            (12, 0.7743, 4),
            (15, 0.4031, 4),
            (18, 0.1857, 4),
        ];
        for (n, want, digits) in annex_b {
            let f = 10f64.powf(f64::from(n) / 10.0);
            let got = weighting_magnitude(Weighting::Wk, f);
            let tol = 0.5 * 10f64.powi(-digits);
            assert!((got - want).abs() <= tol, "n={n} f={f}: {got} vs {want}");
        }
    }

    #[test]
    fn wd_table_values() {
        // ISO 2631-1:1997 Table 3 (factors ×1000 at 0.5, 1, 2, 4, 8, 16 Hz):
        // 853, 1011, 890, 512, 253, 125, to the printed rounding.
        for (f, want) in [
            (0.5, 0.853),
            (1.0, 1.011),
            (2.0, 0.890),
            (4.0, 0.512),
            (8.0, 0.253),
            (16.0, 0.125),
        ] {
            let got = weighting_magnitude(Weighting::Wd, f);
            assert!((got - want).abs() <= 0.0006, "f={f}: {got} vs {want}");
        }
    }

    #[test]
    fn weighting_limits() {
        assert_eq!(weighting_magnitude(Weighting::Wk, 0.0), 0.0);
        let w = weighting(Weighting::Wk, 3.0);
        let wm = weighting(Weighting::Wk, -3.0);
        assert!((w - wm.conj()).norm() < 1e-15);
        assert!(weighting_magnitude(Weighting::Wk, f64::NAN).is_nan());
        assert_eq!("W_k".parse::<Weighting>().unwrap(), Weighting::Wk);
        assert!("wz".parse::<Weighting>().is_err());
    }

    #[test]
    fn fdp_8h_matches_printed_preferred_numbers() {
        // ISO 2631:1978 printed 8 h FDP curve at the 20 bands 1–80 Hz.
        let printed = [
            0.63, 0.56, 0.50, 0.45, 0.40, 0.355, 0.315, 0.315, 0.315, 0.315, 0.40, 0.50, 0.63,
            0.80, 1.0, 1.25, 1.6, 2.0, 2.5, 3.15,
        ];
        let bands = third_octave_bands(1.0, 80.0);
        assert_eq!(bands.len(), printed.len());
        for (b, want) in bands.iter().zip(printed) {
            let got = boundary_ms2(
                Boundary1978::FatigueDecreasedProficiency,
                Exposure::H8,
                b.centre_hz,
            )
            .unwrap();
            assert!(
                (got / want - 1.0).abs() < 0.03,
                "{} Hz: {got} vs {want}",
                b.nominal_hz
            );
        }
    }

    #[test]
    fn boundary_shape_and_range() {
        let fdp = Boundary1978::FatigueDecreasedProficiency;
        // Exactly 2× the flat level at 1 Hz and 10× at 80 Hz.
        let a48 = 1.18;
        assert!((boundary_ms2(fdp, Exposure::H1, 1.0).unwrap() - 2.0 * a48).abs() < 1e-12);
        assert!((boundary_ms2(fdp, Exposure::H1, 80.0).unwrap() - 10.0 * a48).abs() < 1e-12);
        assert_eq!(boundary_ms2(fdp, Exposure::H1, 6.0), Some(a48));
        assert_eq!(boundary_ms2(fdp, Exposure::H8, 0.99), None);
        assert_eq!(boundary_ms2(fdp, Exposure::H8, 80.01), None);
        assert_eq!(boundary_ms2(fdp, Exposure::H8, f64::NAN), None);
        // Continuous at 4 and 8 Hz.
        for f in [4.0, 8.0] {
            let below = boundary_ms2(fdp, Exposure::H8, f - 1e-9).unwrap();
            let above = boundary_ms2(fdp, Exposure::H8, f + 1e-9).unwrap();
            assert!((below - above).abs() < 1e-9);
        }
        // Shorter exposures allow more vibration.
        let levels: Vec<f64> = Exposure::ALL
            .iter()
            .map(|e| boundary_ms2(fdp, *e, 5.0).unwrap())
            .collect();
        assert!(levels.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn exposure_limit_and_reduced_comfort() {
        let (fdp, el, rc) = (
            Boundary1978::FatigueDecreasedProficiency,
            Boundary1978::ExposureLimit,
            Boundary1978::ReducedComfort,
        );
        for e in Exposure::ALL {
            for f in [1.0, 2.5, 5.0, 12.5, 79.43] {
                let a = boundary_ms2(fdp, e, f).unwrap();
                assert!((boundary_ms2(el, e, f).unwrap() / a - 2.0).abs() < 1e-14);
                assert!((a / boundary_ms2(rc, e, f).unwrap() - 3.15).abs() < 1e-13);
            }
        }
        // Printed values: 8 h exposure limit 0.63 m/s², 8 h reduced comfort
        // 0.1 m/s² in the 4–8 Hz range.
        assert!((boundary_ms2(el, Exposure::H8, 5.0).unwrap() - 0.63).abs() < 1e-12);
        assert!((boundary_ms2(rc, Exposure::H8, 5.0).unwrap() - 0.1).abs() < 1e-12);
    }

    #[test]
    fn names_parse_and_display() {
        for e in Exposure::ALL {
            assert_eq!(e.to_string().parse::<Exposure>().unwrap(), e);
        }
        assert_eq!("2.5h".parse::<Exposure>().unwrap(), Exposure::H2_5);
        assert_eq!("25 min".parse::<Exposure>().unwrap(), Exposure::Min25);
        assert_eq!("1MIN".parse::<Exposure>().unwrap(), Exposure::Min1);
        assert_eq!("8 hours".parse::<Exposure>().unwrap(), Exposure::H8);
        let err = "3h".parse::<Exposure>().unwrap_err().to_string();
        assert!(
            err.contains("3h") && err.contains("2.5h") && err.contains("16min"),
            "{err}"
        );
        assert!("h".parse::<Exposure>().is_err());
        for b in Boundary1978::ALL {
            assert_eq!(b.to_string().parse::<Boundary1978>().unwrap(), b);
        }
        assert_eq!(
            "Reduced_Comfort".parse::<Boundary1978>().unwrap(),
            Boundary1978::ReducedComfort
        );
        let err = "comfort".parse::<Boundary1978>().unwrap_err().to_string();
        assert!(err.contains("exposure-limit"), "{err}");
        assert_eq!(Exposure::H8.fdp_flat_ms2(), 0.315);
    }

    #[test]
    fn compare_bands_picks_worst() {
        let bands = third_octave_bands(0.5, 100.0);
        // 0.5 Hz … 100 Hz: bands at n = −3 … 20; 1–80 Hz are n = 0 … 19.
        let mut rms = vec![0.05; bands.len()];
        let i5 = bands.iter().position(|b| b.index == 7).unwrap(); // 5 Hz
        let i40 = bands.iter().position(|b| b.index == 16).unwrap(); // 40 Hz
        rms[i5] = 0.2; // 0.2 / 0.315 = 0.635
        rms[i40] = 1.0; // 1.0 / (0.315·39.81/8) = 0.638
        rms[0] = 100.0; // 0.5 Hz: outside the 1978 range, ignored
        let c = compare_bands(
            &bands,
            &rms,
            Boundary1978::FatigueDecreasedProficiency,
            Exposure::H8,
        );
        assert_eq!(c.ratios.len(), bands.len());
        assert_eq!(c.ratios[0], None);
        assert_eq!(c.ratios.last().copied().flatten(), None); // 100 Hz
        assert_eq!(c.worst_band, Some(i40));
        let want = 1.0 / (0.315 * 10f64.powf(1.6) / 8.0);
        assert!((c.worst_ratio.unwrap() - want).abs() < 1e-12);
        assert!((c.ratios[i5].unwrap() - 0.2 / 0.315).abs() < 1e-12);
        // A short rms slice and a NaN give None, not a panic.
        let c = compare_bands(
            &bands,
            &[f64::NAN],
            Boundary1978::ExposureLimit,
            Exposure::H1,
        );
        assert!(c.ratios.iter().all(Option::is_none));
        assert_eq!(c.worst_band, None);
    }

    #[test]
    fn weighted_rms_of_white_noise() {
        // Flat G = 1 (m/s²)²/Hz between 0.5 and 80 Hz: a_w² = ∫|W|² df.
        // Check against a composite Simpson sum on a fine log grid.
        let (lo, hi) = (0.5_f64, 80.0_f64);
        let n = 20_000;
        let (ul, uh) = (lo.ln(), hi.ln());
        let h = (uh - ul) / f64::from(n);
        let mut simpson = 0.0;
        for k in 0..=n {
            let u = ul + h * f64::from(k);
            let f = u.exp();
            let weight = if k == 0 || k == n {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            };
            simpson += weight * weighting_magnitude(Weighting::Wk, f).powi(2) * f;
        }
        simpson *= h / 3.0;
        let got = weighted_rms_ms2(|_| 1.0, Weighting::Wk, lo, hi).unwrap();
        assert!(
            (got - simpson.sqrt()).abs() < 1e-9 * got,
            "{got} vs {}",
            simpson.sqrt()
        );
        // A narrow band at 8 Hz of mean square 1 gives a_w ≈ |W_k(8)|.
        let narrow = |f: f64| {
            if (7.9..8.1).contains(&f) {
                1.0 / 0.2
            } else {
                0.0
            }
        };
        let a = weighted_rms_ms2(narrow, Weighting::Wk, 7.9, 8.1).unwrap();
        assert!((a - weighting_magnitude(Weighting::Wk, 8.0)).abs() < 2e-3);
        assert!(weighted_rms_ms2(|_| 1.0, Weighting::Wk, 10.0, 1.0).is_err());
        assert!(weighted_rms_ms2(|_| -1.0, Weighting::Wk, 1.0, 10.0).is_err());
        assert!(weighted_rms_ms2(|_| 1.0, Weighting::Wd, 0.0, 10.0).is_ok());
    }

    #[test]
    fn comfort_categories() {
        assert_eq!(comfort_reaction(0.1), "not uncomfortable");
        assert_eq!(comfort_reaction(0.4), "a little uncomfortable");
        assert_eq!(
            comfort_reaction(0.55),
            "a little uncomfortable / fairly uncomfortable"
        );
        assert_eq!(comfort_reaction(0.7), "fairly uncomfortable");
        assert_eq!(
            comfort_reaction(0.9),
            "fairly uncomfortable / uncomfortable"
        );
        assert_eq!(comfort_reaction(1.1), "uncomfortable");
        assert_eq!(comfort_reaction(1.4), "uncomfortable / very uncomfortable");
        assert_eq!(comfort_reaction(1.8), "very uncomfortable");
        assert_eq!(
            comfort_reaction(2.2),
            "very uncomfortable / extremely uncomfortable"
        );
        assert_eq!(comfort_reaction(3.0), "extremely uncomfortable");
        assert_eq!(comfort_reaction(0.315), "a little uncomfortable");
        assert_eq!(comfort_reaction(2.0), "very uncomfortable");
        assert_eq!(comfort_reaction(-1.0), "invalid acceleration");
        assert_eq!(comfort_reaction(f64::NAN), "invalid acceleration");
        for (i, pair) in COMFORT_PAIRS.iter().enumerate() {
            assert_eq!(*pair, format!("{} / {}", COMFORT[i].2, COMFORT[i + 1].2));
        }
        // Every value lands in some category (sweep 0 … 5 m/s²).
        for k in 0..=5000 {
            let a = f64::from(k) * 1e-3;
            assert_ne!(comfort_reaction(a), "unclassified", "a = {a}");
        }
    }
}
