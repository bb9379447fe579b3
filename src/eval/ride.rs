//! Where a point's PSD is evaluated for its ride metrics, shared by both backends.
//!
//! GPU twin: `shaders/frequency_response.wgsl`.
//!
//! This file exists because band mean squares, the W_k-weighted rms and the peak
//! PSD are integrals and maxima of a rational PSD whose resonances may be as
//! narrow as 2ζω with ζ = 1e-5: a fixed frequency grid misses them (the v0.1
//! 256-point log grid was off by up to 75 % near the stability boundary). The
//! total mean square is not integrated at all: it is the Lyapunov value (see
//! `metrics`). Everything else uses the quadrature defined here, whose nodes
//! come from the point's own poles. The kernel `shaders/frequency_response.wgsl`
//! runs this definition for every band, the W_k range and the peak (same
//! tiers, criterion, split rule and golden-section steps, in its precision),
//! with the tables uploaded from [`QuadratureRule`]. The CPU reference takes
//! bands and W_k from closed-form partial fractions where their guard holds
//! (`modal`), and runs this Rust quadrature for the others; its peak search
//! uses the coarser [`QuadratureRule::peak_search`] nodes, refined by Newton's
//! method on the partial fractions (golden section where it has none).
//!
//! # The rule
//!
//! The PSD of output i, G_i(f) = psd_scale_i·|C_i (j ω̃ I − A)⁻¹ d|², ω̃ = s·f,
//! is analytic in f except at the poles f = ±|Im λ|/s + j|Re λ|/s (and their
//! conjugates) of every eigenvalue λ of A (dimensionless time); the W_k weighting
//! adds the poles of its filters. On an interval [u, v] (centre c, half-width
//! h) Gauss–Legendre with n nodes has error ≤ (64/15)·M·ρ^(−2n)/(ρ² − 1) for an
//! integrand analytic inside the Bernstein ellipse E_ρ (foci u, v; Trefethen,
//! *Approximation Theory and Approximation Practice*, Thm 19.3). A pole at z
//! (normalised: z = (f_p − c)/h) lies on the ellipse with
//!
//! ```text
//!   α(z) = (|z − 1| + |z + 1|)/2   (semi-major axis),   ρ(z) = α + √(α² − 1)
//! ```
//!
//! An interval is accepted with the fewest nodes n of the tiers [`TIERS`] whose
//! ρ_n satisfies ρ(z) ≥ ρ_n for every pole, with ρ_n chosen so that
//! ρ_n^(−2n) = 1e-10. Otherwise it is split: at the real part of the pole with
//! the smallest α when that lies inside the middle 90 % of the interval, else at
//! the midpoint. Around a resonance this grades the intervals geometrically
//! down to a width of about the half-power bandwidth, so a resonance of any
//! width gets nodes spaced a fraction of its width. Segments are processed
//! left to right, depth first, left half first: nodes come in increasing
//! frequency, which the peak search uses.
//!
//! Bounds on the work: a split deeper than [`MAX_DEPTH`] levels, or more than
//! [`MAX_INTERVALS`] accepted intervals per point, stops the subdivision and
//! marks the point's band metrics inexact (they are then written absent). The
//! depth limit is reached only for ζ below about 1e-15.
//!
//! # Peak PSD (kernels)
//!
//! Over the nodes of the peak segments the two largest local maxima of each
//! output's PSD are kept with their neighbours; golden-section search refines
//! the maximum inside each bracket [previous node, next node] (or the range
//! ends) in [`peak_iterations`] steps (the second only where its node value is
//! at least half the first's); where a bracket reaches an end of the peak
//! range, that end is evaluated too, and the largest of all these and the
//! best node is the peak. Nodes are spaced a fraction of a resonance's
//! half-power bandwidth around it, so each bracket holds the top of its
//! resonance, and two resonances of nearly equal height are both refined.
//! The CPU's search (`cpu::peak_search`) refines every local maximum of at
//! least half the largest, on the nodes of [`QuadratureRule::peak_search`].
use crate::analysis::iso2631::{self, Weighting};

/// Gauss–Legendre tiers: (nodes n, ρ_n with ρ_n^(−2n) = 1e-10), fewest nodes
/// first.
pub const TIERS: [(usize, f64); 7] = [
    (3, 46.42),
    (4, 17.79),
    (5, 10.0),
    (6, 6.813),
    (8, 4.217),
    (10, 3.163),
    (12, 2.610),
];

/// Deepest split level of one segment.
pub const MAX_DEPTH: u32 = 60;

/// Most accepted intervals per point (all segments together).
pub const MAX_INTERVALS: u32 = 4096;

/// Golden-section steps of the peak refinement (f64 kernels, and the CPU
/// where it has no partial fractions).
/// The bracket starts at most a node spacing wide, which the rule keeps
/// below about one half-power bandwidth of any resonance; 24 steps shrink it
/// by 0.618²⁴ ≈ 1e-5, so that an interior peak's value is within about
/// (1e-5)² relative (the top of a peak is quadratic). A peak at an end of the
/// range is taken from the end itself (the end is evaluated where a bracket
/// reaches it).
pub const PEAK_ITERATIONS_F64: u32 = 24;
/// Golden-section steps in f32 kernels (beyond ~20 steps f32 cannot resolve).
pub const PEAK_ITERATIONS_F32: u32 = 20;

/// Golden-section steps for a precision (`f64 = true` for the CPU and f64 kernels).
pub fn peak_iterations(f64_precision: bool) -> u32 {
    if f64_precision {
        PEAK_ITERATIONS_F64
    } else {
        PEAK_ITERATIONS_F32
    }
}

/// One piece of the frequency axis between consecutive breakpoints, Hz.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    pub lo_hz: f64,
    pub hi_hz: f64,
    /// Index into the judged bands, if the segment lies in one.
    pub band: Option<usize>,
    /// Inside the W_k integration range.
    pub weighted: bool,
    /// Inside the peak-search range.
    pub peak: bool,
}

/// A frequency weighting as a product of biquads in f (Hz):
/// W(f) = Π (n0 + n1·jf + n2·(jf)²)/(d0 + d1·jf + d2·(jf)²), with the poles of
/// |W|² as (|Re|, |Im|) pairs in Hz, and its integration range.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightedRmsSpec {
    pub weighting: Weighting,
    pub lo_hz: f64,
    pub hi_hz: f64,
    /// [n0, n1, n2, d0, d1, d2] per biquad, coefficients of powers of jf.
    pub biquads: Vec<[f64; 6]>,
    /// Poles of |W(f)|² in the f-plane, (|Re f_p|, |Im f_p|), Hz.
    pub poles_hz: Vec<(f64, f64)>,
    /// Multiplies √(∫|W|²G df) to give m/s² (9.80665 for outputs in g).
    pub unit_factor: f64,
}

impl WeightedRmsSpec {
    /// The weighting `w` over [lo, hi] Hz for outputs whose unit is
    /// `unit_factor` m/s².
    pub fn new(w: Weighting, lo_hz: f64, hi_hz: f64, unit_factor: f64) -> WeightedRmsSpec {
        let tau = std::f64::consts::TAU;
        let biquads: Vec<[f64; 6]> = iso2631::biquads(w)
            .iter()
            .map(|q| {
                // s = j·2πf: the coefficient of s^k becomes (2π)^k times that of (jf)^k.
                [
                    q[0],
                    q[1] * tau,
                    q[2] * tau * tau,
                    q[3],
                    q[4] * tau,
                    q[5] * tau * tau,
                ]
            })
            .collect();
        let mut poles_hz = Vec::new();
        for q in &biquads {
            // Roots of d0 + d1 x + d2 x², x = jf; f = −j x.
            let (d0, d1, d2) = (q[3], q[4], q[5]);
            let roots: Vec<(f64, f64)> = if d2 == 0.0 {
                if d1 == 0.0 {
                    vec![]
                } else {
                    vec![(-d0 / d1, 0.0)]
                }
            } else {
                let disc = d1 * d1 - 4.0 * d0 * d2;
                if disc >= 0.0 {
                    let r = disc.sqrt();
                    vec![((-d1 + r) / (2.0 * d2), 0.0), ((-d1 - r) / (2.0 * d2), 0.0)]
                } else {
                    let r = (-disc).sqrt() / (2.0 * d2);
                    vec![(-d1 / (2.0 * d2), r)]
                }
            };
            for (xr, xi) in roots {
                // f = −j(xr + j xi) = xi − j xr.
                poles_hz.push((xi.abs(), xr.abs()));
            }
        }
        WeightedRmsSpec {
            weighting: w,
            lo_hz,
            hi_hz,
            biquads,
            poles_hz,
            unit_factor,
        }
    }

    /// |W(f)|² from the biquads (the kernels evaluate the same product).
    pub fn magnitude_squared(&self, f_hz: f64) -> f64 {
        let mut g = 1.0;
        for q in &self.biquads {
            let f2 = f_hz * f_hz;
            let (nr, ni) = (q[0] - q[2] * f2, q[1] * f_hz);
            let (dr, di) = (q[3] - q[5] * f2, q[4] * f_hz);
            g *= (nr * nr + ni * ni) / (dr * dr + di * di);
        }
        g
    }
}

/// The Gauss–Legendre tables of [`TIERS`] on [−1, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct QuadratureRule {
    /// Per tier: (n, α_n = (ρ_n + 1/ρ_n)/2, offset of its nodes in `nodes`).
    pub tiers: Vec<(usize, f64, usize)>,
    pub nodes: Vec<f64>,
    pub weights: Vec<f64>,
}

impl QuadratureRule {
    /// The tiers of [`TIERS`] with nodes by Newton's method on P_n.
    pub fn new() -> QuadratureRule {
        let mut rule = QuadratureRule {
            tiers: Vec::new(),
            nodes: Vec::new(),
            weights: Vec::new(),
        };
        for &(n, rho) in &TIERS {
            let (x, w) = gauss_legendre(n);
            rule.tiers
                .push((n, 0.5 * (rho + 1.0 / rho), rule.nodes.len()));
            rule.nodes.extend(x);
            rule.weights.extend(w);
        }
        rule
    }

    /// The node placement of the peak search (both backends): one tier of
    /// three Gauss nodes (0, ±√(3/5)), accepted where every pole's ellipse
    /// has α ≥ [`PEAK_SEARCH_ALPHA`]. A pole at height γ above the point x·h
    /// of an accepted interval (centre 0, half-width h, |x| ≤ 1) lies outside
    /// the ellipse x²/α² + y²/(α² − 1) = 1, so h ≤ γ/(0.75·√(1 − x²/α²)),
    /// and the node nearest to x·h is at most 0.55 γ away (the worst case is
    /// x ≈ 0.39): every resonance of half-power half-width γ has a node
    /// within its half-power band, at ≥ 0.77 of its top for a Lorentzian.
    /// (Two nodes would give 0.94 γ; tried, they also lost a broad maximum
    /// of the c.g. PSD, 1.6 % below the true one, at a point of
    /// `active-critical-gains`, so the tier keeps three.) Its weights are
    /// not used.
    pub fn peak_search() -> QuadratureRule {
        let (nodes, weights) = gauss_legendre(3);
        QuadratureRule {
            tiers: vec![(3, PEAK_SEARCH_ALPHA, 0)],
            nodes,
            weights,
        }
    }
}

/// The ellipse bound of [`QuadratureRule::peak_search`] (ρ = 2).
pub const PEAK_SEARCH_ALPHA: f64 = 1.25;

impl Default for QuadratureRule {
    fn default() -> Self {
        QuadratureRule::new()
    }
}

/// Gauss–Legendre nodes (increasing) and weights of order n on [−1, 1]
/// (Newton on the three-term recurrence; exact to a few ulps for n ≤ 64).
pub fn gauss_legendre(n: usize) -> (Vec<f64>, Vec<f64>) {
    let mut x = vec![0.0; n];
    let mut w = vec![0.0; n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, z);
            for k in 2..=n {
                let kf = k as f64;
                let p2 = ((2.0 * kf - 1.0) * z * p1 - (kf - 1.0) * p0) / kf;
                p0 = p1;
                p1 = p2;
            }
            let pn = if n == 0 { 1.0 } else { p1 };
            let pn1 = if n == 0 { 0.0 } else { p0 };
            dp = nf * (z * pn - pn1) / (z * z - 1.0);
            let dz = pn / dp;
            z -= dz;
            if dz.abs() < 1e-16 {
                break;
            }
        }
        x[i] = -z;
        x[n - 1 - i] = z;
        let wi = 2.0 / ((1.0 - z * z) * dp * dp);
        w[i] = wi;
        w[n - 1 - i] = wi;
    }
    (x, w)
}

/// The poles of a point's PSD in the f-plane, (|Re|, |Im|) Hz, from the
/// eigenvalues (re, im) of A in dimensionless time and ω̃ = `omega_scale`·f:
/// f_p = (|Im λ| + j|Re λ|)/omega_scale. One entry per real eigenvalue and per
/// complex pair (the one with Im λ ≥ 0), then `extra` (the weighting's).
pub fn poles_hz(eigs: &[(f64, f64)], omega_scale: f64, extra: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = eigs
        .iter()
        .filter(|e| e.1 >= 0.0)
        .map(|e| (e.1.abs() / omega_scale, e.0.abs() / omega_scale))
        .collect();
    p.extend_from_slice(extra);
    p
}

/// Smallest squared semi-major axis α² of the Bernstein ellipses (foci u, v)
/// through the poles ±re + j·im, and the real part of the pole that attains
/// it. With d± = |z ∓ 1|, α = (d₊ + d₋)/2 and α² = (x² + y² + 1 + d₊d₋)/2:
/// one square root per pole. Of a pole's two mirror images only the one on
/// the centre's side of 0 can attain the minimum (α grows with |x| at fixed
/// y, and |re − c| ≤ |−re − c| for re ≥ 0 and c ≥ 0), so only that one is
/// tried; the kernel does the same.
fn min_alpha_sq(u: f64, v: f64, poles: &[(f64, f64)]) -> (f64, f64) {
    let c = 0.5 * (u + v);
    let inv_h = 2.0 / (v - u);
    let mut best = (f64::INFINITY, c);
    for &(re, im) in poles {
        let y = im * inv_h;
        let y2 = y * y;
        let sre = if c < 0.0 { -re } else { re };
        let x = (sre - c) * inv_h;
        let d2 = ((x - 1.0) * (x - 1.0) + y2) * ((x + 1.0) * (x + 1.0) + y2);
        let a2 = 0.5 * (x * x + y2 + 1.0 + d2.sqrt());
        if a2 < best.0 {
            best = (a2, sre);
        }
    }
    best
}

/// Visit every quadrature node of `segments` for a point with `poles`
/// (see the module doc): `visit(segment index, f_hz, weight_hz)`, in
/// increasing f. Returns false if the depth or interval limit stopped the
/// subdivision (the sums are then not to the stated accuracy).
pub fn for_each_node(
    rule: &QuadratureRule,
    segments: &[Segment],
    poles: &[(f64, f64)],
    mut visit: impl FnMut(usize, f64, f64),
) -> bool {
    let mut exact = true;
    let mut intervals = 0u32;
    let mut stack: Vec<(f64, f64, u32)> = Vec::with_capacity(MAX_DEPTH as usize + 2);
    let last = rule.tiers.len() - 1;
    for (si, seg) in segments.iter().enumerate() {
        stack.clear();
        stack.push((seg.lo_hz, seg.hi_hz, 0));
        while let Some((u, v, depth)) = stack.pop() {
            let (alpha_sq, split_at) = min_alpha_sq(u, v, poles);
            let tier = rule.tiers.iter().position(|t| alpha_sq >= t.1 * t.1);
            let give_up = depth >= MAX_DEPTH || intervals >= MAX_INTERVALS;
            let tier = match (tier, give_up) {
                (Some(t), _) => t,
                (None, true) => {
                    exact = false;
                    last
                }
                (None, false) => {
                    let w = v - u;
                    let mid = if split_at > u + 0.05 * w && split_at < v - 0.05 * w {
                        split_at
                    } else {
                        u + 0.5 * w
                    };
                    stack.push((mid, v, depth + 1));
                    stack.push((u, mid, depth + 1));
                    continue;
                }
            };
            if intervals >= MAX_INTERVALS {
                exact = false;
                continue;
            }
            intervals += 1;
            let (n, _, off) = rule.tiers[tier];
            let c = 0.5 * (u + v);
            let h = 0.5 * (v - u);
            for k in 0..n {
                visit(si, c + h * rule.nodes[off + k], h * rule.weights[off + k]);
            }
        }
    }
    exact
}

/// Breakpoints and segments of a ride specification: the union of the judged
/// bands, the weighting range and the peak range, cut at every endpoint.
/// Bands must not overlap (checked by the caller).
pub fn segments(
    bands: &[(f64, f64, f64)],
    weighted: Option<(f64, f64)>,
    peak: (f64, f64),
) -> Vec<Segment> {
    let mut cuts: Vec<f64> = vec![peak.0, peak.1];
    for b in bands {
        cuts.push(b.0);
        cuts.push(b.1);
    }
    if let Some((lo, hi)) = weighted {
        cuts.push(lo);
        cuts.push(hi);
    }
    cuts.sort_by(f64::total_cmp);
    cuts.dedup();
    let mut out = Vec::new();
    for w in cuts.windows(2) {
        let (lo, hi) = (w[0], w[1]);
        let mid = 0.5 * (lo + hi);
        let band = bands.iter().position(|b| b.0 <= mid && mid <= b.1);
        let in_w = weighted.is_some_and(|(a, b)| a <= mid && mid <= b);
        let in_p = peak.0 <= mid && mid <= peak.1;
        if band.is_some() || in_w || in_p {
            out.push(Segment {
                lo_hz: lo,
                hi_hz: hi,
                band,
                weighted: in_w,
                peak: in_p,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn gauss_legendre_is_exact_for_polynomials() {
        for &(n, _) in &TIERS {
            let (x, w) = gauss_legendre(n);
            assert!(x.windows(2).all(|p| p[0] < p[1]));
            for deg in 0..2 * n {
                let got: f64 = x.iter().zip(&w).map(|(x, w)| w * x.powi(deg as i32)).sum();
                let exact = if deg % 2 == 1 {
                    0.0
                } else {
                    2.0 / (deg as f64 + 1.0)
                };
                assert!(
                    (got - exact).abs() < 1e-14,
                    "n {n} degree {deg}: {got} vs {exact}"
                );
            }
        }
    }

    #[test]
    fn tiers_meet_their_nominal_bound() {
        for &(n, rho) in &TIERS {
            let e = rho.powf(-2.0 * n as f64);
            assert!((e / 1e-10 - 1.0).abs() < 0.01, "n {n}: ρ^-2n = {e:e}");
        }
    }

    /// A Lorentzian of any width integrates to its exact arctangent.
    #[test]
    fn lorentzian_of_any_width() {
        let rule = QuadratureRule::new();
        for &gamma in &[1e-5, 1e-3, 0.1, 1.0, 10.0] {
            let f0 = 3.0;
            let segs = [Segment {
                lo_hz: 1.0,
                hi_hz: 10.0,
                band: Some(0),
                weighted: false,
                peak: true,
            }];
            let mut sum = 0.0;
            let mut nodes = 0;
            let exact = for_each_node(&rule, &segs, &[(f0, gamma)], |_, f, w| {
                sum += w * gamma / ((f - f0).powi(2) + gamma * gamma);
                nodes += 1;
            });
            assert!(exact);
            let truth = ((10.0 - f0) / gamma).atan() - ((1.0 - f0) / gamma).atan();
            assert!(
                (sum - truth).abs() < 1e-9 * truth,
                "γ {gamma}: {sum} vs {truth} ({nodes} nodes)"
            );
        }
    }

    /// The peak-search nodes put one within 0.55 γ of every resonance
    /// (f0 + jγ), whatever its width and position, beside other poles: the
    /// bound of [`QuadratureRule::peak_search`]'s doc.
    #[test]
    fn peak_nodes_fall_inside_every_half_power_band() {
        let rule = QuadratureRule::peak_search();
        let range = [Segment {
            lo_hz: 0.05,
            hi_hz: 80.0,
            band: None,
            weighted: false,
            peak: true,
        }];
        let mut worst: f64 = 0.0;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x9EA4);
        let mut uniform = || rng.random::<f64>();
        for _ in 0..2000 {
            let f0 = 0.05 * (1600.0f64).powf(uniform());
            let gamma = f0 * 10f64.powf(-5.0 + 5.0 * uniform());
            let others = [(0.0, 0.3 + uniform()), (40.0 * uniform(), 0.1 + uniform())];
            let poles = [(f0, gamma), others[0], others[1]];
            let mut nearest = f64::INFINITY;
            assert!(for_each_node(&rule, &range, &poles, |_, f, _| {
                nearest = nearest.min((f - f0).abs());
            }));
            worst = worst.max(nearest / gamma);
        }
        assert!(
            worst <= 0.55,
            "a resonance's nearest node is {worst:.3} γ away"
        );
    }

    #[test]
    fn weighting_biquads_match_iso2631() {
        let w = WeightedRmsSpec::new(Weighting::Wk, 0.5, 80.0, 9.80665);
        for &f in &[0.1, 0.5, 1.0, 4.0, 12.5, 80.0, 300.0] {
            let a = w.magnitude_squared(f);
            let b = iso2631::weighting(Weighting::Wk, f).norm_sqr();
            assert!((a - b).abs() <= 1e-12 * b, "f {f}: {a} vs {b}");
        }
        assert_eq!(w.poles_hz.len(), 4);
        assert!(w.poles_hz.iter().all(|p| p.1 > 0.0));
    }

    #[test]
    fn segments_cut_at_every_endpoint() {
        let s = segments(
            &[(1.0, 2.0, 1.0), (2.0, 4.0, 1.0)],
            Some((0.5, 3.0)),
            (0.1, 4.0),
        );
        let cuts: Vec<(f64, f64)> = s.iter().map(|s| (s.lo_hz, s.hi_hz)).collect();
        assert_eq!(
            cuts,
            vec![(0.1, 0.5), (0.5, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0)]
        );
        assert_eq!(s[2].band, Some(0));
        assert_eq!(s[3].band, Some(1));
        assert!(s[1].weighted && !s[0].weighted && !s[4].weighted);
        assert!(s.iter().all(|s| s.peak));
    }
}
