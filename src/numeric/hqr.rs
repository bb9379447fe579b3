//! Eigenvalues of an upper Hessenberg matrix by Francis double-shift QR with
//! exceptional shifts (LAPACK `dlahqr`, eigenvalues only), in f64.
//!
//! GPU twin: `shaders/francis_qr.wgsl`.
//!
//! Why it exists: nalgebra's real Schur decomposition has no exceptional
//! shifts, so it stalls wherever the standard double shift (the eigenvalues of
//! the trailing 2×2) makes no progress — the cyclic permutation matrices are the
//! textbook case, and a few TRACV closed loops near the stability boundary
//! stall the same way. The CPU sweep backend (`eval::cpu`) tries nalgebra
//! first and this second, independent algorithm only when nalgebra does not
//! converge, before it flags a point `converged = 0`. It follows `dlahqr`, not
//! the GPU kernel: the Ahues–Kressner deflation test, real shifts collapsed to
//! the one nearer h_ii, the search for two consecutive small subdiagonals
//! (start of the bulge), `dlarfg` reflectors, `dlanv2` standardisation of the
//! 2×2 blocks, and an ad-hoc (exceptional) shift after every 10 iterations
//! without a deflation.
//!
//! In [`hessenberg_eigenvalues`] subdiagonal entries below LAPACK's smlnum =
//! n·2^-1022/ε (≈ 1e-291) count as zero; [`eigenvalues`] scales by a power of
//! two first, so it keeps relative accuracy over the whole exponent range.
//!
//! Invariant: `None` (never a silent value) when the matrix is not finite, when
//! the total iteration count would exceed [`HqrOptions::max_iter`], when one
//! eigenvalue (one deflation) needs more than 30·max(10, n) iterations, or when
//! any computed eigenvalue is not finite.
use nalgebra::{Complex, DMatrix};

/// Iteration controls.
#[derive(Clone, Copy, Debug)]
pub struct HqrOptions {
    /// Cap on the total number of double-shift QR iterations (Francis steps)
    /// over all eigenvalues; more than this gives `None`. Deflations cost
    /// nothing.
    pub max_iter: usize,
    /// LAPACK's ad-hoc shifts after 10 and 20 iterations without a deflation.
    /// Off only to demonstrate (in tests) the stalls they cure.
    pub exceptional_shifts: bool,
}

impl HqrOptions {
    /// `max_iter` total iterations, exceptional shifts on.
    pub fn capped(max_iter: usize) -> HqrOptions {
        HqrOptions {
            max_iter,
            exceptional_shifts: true,
        }
    }
}

/// Iterations since the last deflation after which an exceptional shift is
/// used (LAPACK's KEXSH).
const EXCEPTIONAL_EVERY: usize = 10;

/// Eigenvalues of a general square matrix: an exact power-of-two scaling to
/// max |a_ij| ∈ [1, 2) (nalgebra's Householder norms square the entries, which
/// under- or overflows beyond about 1e±150), nalgebra's Hessenberg reduction,
/// then [`hessenberg_eigenvalues`]. No balancing (the caller balances if the
/// matrix is graded).
pub fn eigenvalues(a: &DMatrix<f64>, opts: HqrOptions) -> Option<Vec<Complex<f64>>> {
    assert!(a.is_square(), "eigenvalues of a non-square matrix");
    let n = a.nrows();
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    if n == 0 {
        return Some(Vec::new());
    }
    let amax = a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let e = crate::numeric::eig::power_of_two_exponent(amax);
    let h = nalgebra::linalg::Hessenberg::new(a * 2f64.powi(-e)).unpack_h();
    let mut rows: Vec<f64> = (0..n * n).map(|k| h[(k / n, k % n)]).collect();
    let scale = 2f64.powi(e);
    let eig = hessenberg_eigenvalues(&mut rows, n, opts)?;
    let eig: Vec<Complex<f64>> = eig.into_iter().map(|z| z * scale).collect();
    eig.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(eig)
}

/// Eigenvalues of the upper Hessenberg matrix `h` (n × n, row-major; entries
/// below the first subdiagonal are taken as zero), which is overwritten. The
/// order is that of the diagonal of the final quasi-triangular form; complex
/// pairs are adjacent, positive imaginary part first.
pub fn hessenberg_eigenvalues(
    h: &mut [f64],
    n: usize,
    opts: HqrOptions,
) -> Option<Vec<Complex<f64>>> {
    assert_eq!(h.len(), n * n, "h must be n × n");
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let at = |r: usize, c: usize| r * n + c;
    for r in 2..n {
        for c in 0..r - 1 {
            h[at(r, c)] = 0.0;
        }
    }
    let mut wr = vec![0.0; n];
    let mut wi = vec![0.0; n];
    if n == 0 {
        return Some(Vec::new());
    }
    let smlnum = f64::MIN_POSITIVE * (n as f64 / f64::EPSILON);
    let per_eigenvalue = 30 * n.max(10);
    let mut total = 0usize;

    // The active block is rows/columns l..=i; i moves up as eigenvalues deflate.
    let mut i = n - 1;
    loop {
        let mut l = 0usize;
        let mut since_deflation = 0usize;
        loop {
            l = small_subdiagonal(h, n, l, i, smlnum);
            if l > 0 {
                h[at(l, l - 1)] = 0.0;
            }
            if l + 1 >= i {
                break; // a 1×1 (l = i) or 2×2 (l = i − 1) block split off
            }
            if since_deflation >= per_eigenvalue || total >= opts.max_iter {
                return None;
            }
            since_deflation += 1;
            total += 1;
            francis_step(h, n, l, i, since_deflation, opts.exceptional_shifts);
        }
        if l == i {
            wr[i] = h[at(i, i)];
            wi[i] = 0.0;
        } else {
            let (a, b, c, d) = (
                h[at(i - 1, i - 1)],
                h[at(i - 1, i)],
                h[at(i, i - 1)],
                h[at(i, i)],
            );
            let (r1, i1, r2, i2) = lanv2(a, b, c, d);
            (wr[i - 1], wi[i - 1], wr[i], wi[i]) = (r1, i1, r2, i2);
        }
        if l == 0 {
            break;
        }
        i = l - 1;
    }
    let eig: Vec<Complex<f64>> = wr
        .iter()
        .zip(&wi)
        .map(|(&re, &im)| Complex::new(re, im))
        .collect();
    eig.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(eig)
}

/// The lowest row k in l..=i whose subdiagonal h(k, k−1) is negligible
/// (Ahues–Kressner), searching up from i; l when there is none.
fn small_subdiagonal(h: &[f64], n: usize, l: usize, i: usize, smlnum: f64) -> usize {
    let at = |r: usize, c: usize| r * n + c;
    let ulp = f64::EPSILON; // dlamch('P') = 2^-52
    let mut k = i;
    while k > l {
        let sub = h[at(k, k - 1)].abs();
        if sub <= smlnum {
            break;
        }
        let mut tst = h[at(k - 1, k - 1)].abs() + h[at(k, k)].abs();
        if tst == 0.0 {
            if k >= 2 {
                tst += h[at(k - 1, k - 2)].abs();
            }
            if k + 1 < n {
                tst += h[at(k + 1, k)].abs();
            }
        }
        if sub <= ulp * tst {
            let sup = h[at(k - 1, k)].abs();
            let (ab, ba) = (sub.max(sup), sub.min(sup));
            let diff = (h[at(k - 1, k - 1)] - h[at(k, k)]).abs();
            let hkk = h[at(k, k)].abs();
            let (aa, bb) = (hkk.max(diff), hkk.min(diff));
            let s = aa + ab;
            if ba * (ab / s) <= smlnum.max(ulp * (bb * (aa / s))) {
                break;
            }
        }
        k -= 1;
    }
    k
}

/// The double shift as (rt1r, rt1i, rt2r, rt2i).
type Shifts = (f64, f64, f64, f64);

/// One double-shift QR sweep on the unreduced block l..=i (i ≥ l + 2), the
/// `kdefl`-th iteration since the last deflation (`dlahqr` labels 50–130).
fn francis_step(h: &mut [f64], n: usize, l: usize, i: usize, kdefl: usize, exceptional: bool) {
    let shifts = double_shift(h, n, l, i, kdefl, exceptional);
    let (m, v) = bulge_start(h, n, l, i, shifts);
    chase_bulge(h, n, l, i, m, v);
}

/// The two shifts (rt1, rt2) as eigenvalues of the trailing 2 × 2 block, or of
/// an ad-hoc block every `EXCEPTIONAL_EVERY` iterations when `exceptional`; a
/// real pair collapses to the one nearer h22.
fn double_shift(
    h: &[f64],
    n: usize,
    l: usize,
    i: usize,
    kdefl: usize,
    exceptional: bool,
) -> Shifts {
    let at = |r: usize, c: usize| r * n + c;
    const DAT1: f64 = 0.75;
    const DAT2: f64 = -0.4375;
    let (mut h11, mut h12, mut h21, mut h22) =
        if exceptional && kdefl.is_multiple_of(2 * EXCEPTIONAL_EVERY) {
            // Ad-hoc shift from the bottom of the block.
            let s = h[at(i, i - 1)].abs() + h[at(i - 1, i - 2)].abs();
            let h11 = DAT1 * s + h[at(i, i)];
            (h11, DAT2 * s, s, h11)
        } else if exceptional && kdefl.is_multiple_of(EXCEPTIONAL_EVERY) {
            // Ad-hoc shift from the top of the block.
            let s = h[at(l + 1, l)].abs() + h[at(l + 2, l + 1)].abs();
            let h11 = DAT1 * s + h[at(l, l)];
            (h11, DAT2 * s, s, h11)
        } else {
            (
                h[at(i - 1, i - 1)],
                h[at(i - 1, i)],
                h[at(i, i - 1)],
                h[at(i, i)],
            )
        };
    let s = h11.abs() + h12.abs() + h21.abs() + h22.abs();
    if s == 0.0 {
        return (0.0, 0.0, 0.0, 0.0);
    }
    h11 /= s;
    h21 /= s;
    h12 /= s;
    h22 /= s;
    let tr = (h11 + h22) / 2.0;
    let det = (h11 - tr) * (h22 - tr) - h12 * h21;
    let rtdisc = det.abs().sqrt();
    if det >= 0.0 {
        (tr * s, rtdisc * s, tr * s, -rtdisc * s)
    } else {
        let (a, b) = (tr + rtdisc, tr - rtdisc);
        let r = if (a - h22).abs() <= (b - h22).abs() {
            a * s
        } else {
            b * s
        };
        (r, 0.0, r, 0.0)
    }
}

/// Look for two consecutive small subdiagonal elements: the row m where the
/// bulge starts and the first column of the shifted product there (scaled).
fn bulge_start(h: &[f64], n: usize, l: usize, i: usize, shifts: Shifts) -> (usize, [f64; 3]) {
    let at = |r: usize, c: usize| r * n + c;
    let ulp = f64::EPSILON;
    let (rt1r, rt1i, rt2r, rt2i) = shifts;
    let mut m = i - 2;
    let mut v = [0.0f64; 3];
    loop {
        let s = (h[at(m, m)] - rt2r).abs() + rt2i.abs() + h[at(m + 1, m)].abs();
        let h21s = h[at(m + 1, m)] / s;
        v[0] = h21s * h[at(m, m + 1)] + (h[at(m, m)] - rt1r) * ((h[at(m, m)] - rt2r) / s)
            - rt1i * (rt2i / s);
        v[1] = h21s * (h[at(m, m)] + h[at(m + 1, m + 1)] - rt1r - rt2r);
        v[2] = h21s * h[at(m + 2, m + 1)];
        let s = v[0].abs() + v[1].abs() + v[2].abs();
        for x in &mut v {
            *x /= s;
        }
        if m == l {
            break;
        }
        let h00 = h[at(m, m - 1)].abs() * (v[1].abs() + v[2].abs());
        let h01 = ulp
            * v[0].abs()
            * (h[at(m - 1, m - 1)].abs() + h[at(m, m)].abs() + h[at(m + 1, m + 1)].abs());
        if h00 <= h01 {
            break;
        }
        m -= 1;
    }
    (m, v)
}

/// Chase the bulge from row m down to row i. Eigenvalues only: the reflectors
/// act on the active block l..=i (LAPACK's WANTT = false: I1 = L, I2 = I).
fn chase_bulge(h: &mut [f64], n: usize, l: usize, i: usize, m: usize, mut v: [f64; 3]) {
    let at = |r: usize, c: usize| r * n + c;
    for k in m..i {
        let nr = 3.min(i - k + 1);
        if k > m {
            for (r, x) in v.iter_mut().enumerate().take(nr) {
                *x = h[at(k + r, k - 1)];
            }
        }
        let (head, tail) = v.split_at_mut(1);
        let t1 = larfg(&mut head[0], &mut tail[..nr - 1]);
        if k > m {
            h[at(k, k - 1)] = v[0];
            h[at(k + 1, k - 1)] = 0.0;
            if k + 1 < i {
                h[at(k + 2, k - 1)] = 0.0;
            }
        } else if m > l {
            // LAPACK's form of h(k,k−1) = −h(k,k−1), safe when v2, v3 underflow.
            h[at(k, k - 1)] *= 1.0 - t1;
        }
        let v2 = v[1];
        let t2 = t1 * v2;
        if nr == 3 {
            let v3 = v[2];
            let t3 = t1 * v3;
            for j in k..=i {
                let sum = h[at(k, j)] + v2 * h[at(k + 1, j)] + v3 * h[at(k + 2, j)];
                h[at(k, j)] -= sum * t1;
                h[at(k + 1, j)] -= sum * t2;
                h[at(k + 2, j)] -= sum * t3;
            }
            for j in l..=(k + 3).min(i) {
                let sum = h[at(j, k)] + v2 * h[at(j, k + 1)] + v3 * h[at(j, k + 2)];
                h[at(j, k)] -= sum * t1;
                h[at(j, k + 1)] -= sum * t2;
                h[at(j, k + 2)] -= sum * t3;
            }
        } else if nr == 2 {
            for j in k..=i {
                let sum = h[at(k, j)] + v2 * h[at(k + 1, j)];
                h[at(k, j)] -= sum * t1;
                h[at(k + 1, j)] -= sum * t2;
            }
            for j in l..=i {
                let sum = h[at(j, k)] + v2 * h[at(j, k + 1)];
                h[at(j, k)] -= sum * t1;
                h[at(j, k + 1)] -= sum * t2;
            }
        }
    }
}

/// LAPACK `dlarfg`: the elementary reflector H = I − τ (1; v)(1; v)ᵀ with
/// H (α; x) = (β; 0). Overwrites α with β and x with v; returns τ.
fn larfg(alpha: &mut f64, x: &mut [f64]) -> f64 {
    let norm = |x: &[f64]| x.iter().fold(0.0f64, |a, &b| a.hypot(b));
    let mut xnorm = norm(x);
    if xnorm == 0.0 {
        return 0.0;
    }
    let mut beta = -alpha.hypot(xnorm).copysign(*alpha);
    let safmin = f64::MIN_POSITIVE / (f64::EPSILON / 2.0);
    let mut knt = 0;
    if beta.abs() < safmin {
        // β may be inaccurate: scale x and recompute.
        let rsafmn = 1.0 / safmin;
        while beta.abs() < safmin && knt < 20 {
            knt += 1;
            for v in x.iter_mut() {
                *v *= rsafmn;
            }
            beta *= rsafmn;
            *alpha *= rsafmn;
        }
        xnorm = norm(x);
        beta = -alpha.hypot(xnorm).copysign(*alpha);
    }
    let tau = (beta - *alpha) / beta;
    let scal = 1.0 / (*alpha - beta);
    for v in x.iter_mut() {
        *v *= scal;
    }
    for _ in 0..knt {
        beta *= safmin;
    }
    *alpha = beta;
    tau
}

/// Fortran SIGN(1, x): +1 for x ≥ +0.
fn sign1(x: f64) -> f64 {
    1.0f64.copysign(x)
}

/// LAPACK `dlanv2`, eigenvalues only: the Schur standardisation of the real
/// 2×2 block [a b; c d]; returns (rt1r, rt1i, rt2r, rt2i). Equal-diagonal
/// standard form for a complex pair, upper triangular for a real pair, so
/// nearly equal real eigenvalues are not turned into a complex pair by
/// rounding.
fn lanv2(mut a: f64, mut b: f64, mut c: f64, mut d: f64) -> (f64, f64, f64, f64) {
    const MULTPL: f64 = 4.0;
    let eps = f64::EPSILON;
    // SAFMN2 = 2^int(log2(safmin / eps) / 2) with dlamch's eps = 2^-53.
    let safmn2 = 2f64.powi(-484);
    let safmx2 = 1.0 / safmn2;
    if c == 0.0 {
    } else if b == 0.0 {
        std::mem::swap(&mut a, &mut d);
        b = -c;
        c = 0.0;
    } else if a - d == 0.0 && sign1(b) != sign1(c) {
    } else {
        let mut temp = a - d;
        let mut p = 0.5 * temp;
        let bcmax = b.abs().max(c.abs());
        let bcmis = b.abs().min(c.abs()) * sign1(b) * sign1(c);
        let mut scale = p.abs().max(bcmax);
        let mut z = (p / scale) * p + (bcmax / scale) * bcmis;
        if z >= MULTPL * eps {
            // Real eigenvalues.
            z = p + (scale.sqrt() * z.sqrt()).copysign(p);
            a = d + z;
            d -= (bcmax / z) * bcmis;
            b -= c;
            c = 0.0;
        } else {
            // Complex or nearly equal real eigenvalues: make the diagonal equal.
            let mut sigma = b + c;
            for _ in 0..=20 {
                scale = temp.abs().max(sigma.abs());
                if scale >= safmx2 {
                    sigma *= safmn2;
                    temp *= safmn2;
                } else if scale <= safmn2 {
                    sigma *= safmx2;
                    temp *= safmx2;
                } else {
                    break;
                }
            }
            p = 0.5 * temp;
            let tau = sigma.hypot(temp);
            let cs = (0.5 * (1.0 + sigma.abs() / tau)).sqrt();
            let sn = -(p / (tau * cs)) * sign1(sigma);
            let aa = a * cs + b * sn;
            let bb = -a * sn + b * cs;
            let cc = c * cs + d * sn;
            let dd = -c * sn + d * cs;
            a = aa * cs + cc * sn;
            b = bb * cs + dd * sn;
            c = -aa * sn + cc * cs;
            d = -bb * sn + dd * cs;
            let mid = 0.5 * (a + d);
            a = mid;
            d = mid;
            if c != 0.0 {
                if b != 0.0 {
                    if sign1(b) == sign1(c) {
                        // Real eigenvalues after all: triangularise.
                        let p = (b.abs().sqrt() * c.abs().sqrt()).copysign(c);
                        a = mid + p;
                        d = mid - p;
                        b -= c;
                        c = 0.0;
                    }
                } else {
                    b = -c;
                    c = 0.0;
                }
            }
        }
    }
    if c == 0.0 {
        (a, 0.0, d, 0.0)
    } else {
        let im = b.abs().sqrt() * c.abs().sqrt();
        (a, im, d, -im)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn frobenius(a: &DMatrix<f64>) -> f64 {
        a.iter().map(|v| v * v).sum::<f64>().sqrt()
    }

    /// Largest distance between `got` and `want` matched as multisets (greedy
    /// nearest neighbour, each computed value used once).
    fn set_distance(got: &[Complex<f64>], want: &[Complex<f64>]) -> f64 {
        assert_eq!(got.len(), want.len());
        let mut used = vec![false; got.len()];
        let mut worst = 0.0f64;
        for w in want {
            let (j, d) = got
                .iter()
                .enumerate()
                .filter(|(j, _)| !used[*j])
                .map(|(j, g)| (j, (g - w).norm()))
                .fold(
                    (usize::MAX, f64::INFINITY),
                    |a, b| if b.1 < a.1 { b } else { a },
                );
            used[j] = true;
            worst = worst.max(d);
        }
        worst
    }

    fn nalgebra_eigs(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
        let n = a.nrows();
        nalgebra::Schur::try_new(a.clone(), f64::EPSILON, 1000 * n)
            .map(|s| s.complex_eigenvalues().iter().copied().collect())
    }

    /// Orthogonal Q from the QR factorisation of a seeded random matrix.
    fn random_orthogonal(n: usize, rng: &mut ChaCha8Rng) -> DMatrix<f64> {
        let m = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
        m.qr().q()
    }

    fn rotate(b: &DMatrix<f64>, seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let q = random_orthogonal(b.nrows(), &mut rng);
        &q * b * q.transpose()
    }

    fn cyclic(n: usize) -> DMatrix<f64> {
        DMatrix::from_fn(n, n, |i, j| f64::from(u8::from(i == (j + 1) % n)))
    }

    fn roots_of_unity(n: usize) -> Vec<Complex<f64>> {
        (0..n)
            .map(|k| Complex::from_polar(1.0, 2.0 * std::f64::consts::PI * k as f64 / n as f64))
            .collect()
    }

    /// Companion matrix of the monic polynomial with the given roots.
    fn companion(roots: &[f64]) -> DMatrix<f64> {
        let n = roots.len();
        // Coefficients of Π (s − r), highest first.
        let mut c = vec![1.0];
        for &r in roots {
            let mut next = vec![0.0; c.len() + 1];
            for (k, &ck) in c.iter().enumerate() {
                next[k] += ck;
                next[k + 1] -= r * ck;
            }
            c = next;
        }
        DMatrix::from_fn(n, n, |i, j| {
            if i == 0 {
                -c[j + 1]
            } else {
                f64::from(u8::from(i == j + 1))
            }
        })
    }

    fn opts() -> HqrOptions {
        HqrOptions::capped(10_000)
    }

    #[test]
    fn agrees_with_nalgebra_on_seeded_random_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(1977);
        let mut worst = (0.0f64, 0usize, 0usize);
        for n in 1..=12 {
            for trial in 0..40 {
                let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
                let mine = eigenvalues(&a, opts()).expect("hqr converged");
                let theirs = nalgebra_eigs(&a).expect("nalgebra converged");
                // Random matrices have eigenvalue condition numbers of a few
                // hundred at most at these sizes; the backward error is
                // O(n ε ‖A‖).
                let tol = 1e4 * n as f64 * f64::EPSILON * frobenius(&a).max(1.0);
                let d = set_distance(&mine, &theirs);
                if d / tol > worst.0 {
                    worst = (d / tol, n, trial);
                }
                assert!(
                    d <= tol,
                    "n {n} trial {trial}: distance {d:.3e} > {tol:.3e}"
                );
                // The trace is the eigenvalue sum (a check independent of nalgebra).
                let sum: Complex<f64> = mine.iter().sum();
                assert!(
                    (sum.re - a.trace()).abs() <= tol && sum.im.abs() <= tol,
                    "n {n} trial {trial}: Σλ = {sum} vs trace {}",
                    a.trace()
                );
            }
        }
        eprintln!(
            "worst distance/tol {:.3} at n {} trial {}",
            worst.0, worst.1, worst.2
        );
    }

    #[test]
    fn complex_pairs_are_conjugate_and_adjacent() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in 2..=8 {
            let a = DMatrix::from_fn(n, n, |_, _| rng.random_range(-1.0..1.0));
            let e = eigenvalues(&a, opts()).unwrap();
            let mut k = 0;
            while k < n {
                if e[k].im != 0.0 {
                    assert!(e[k].im > 0.0 && e[k + 1] == e[k].conj(), "{e:?}");
                    k += 2;
                } else {
                    k += 1;
                }
            }
        }
    }

    /// The textbook stall: on a cyclic permutation matrix (already Hessenberg)
    /// the standard double shift reproduces the matrix exactly. Without
    /// exceptional shifts no iteration count helps; with them it converges in
    /// a few iterations.
    #[test]
    fn cyclic_permutations_need_exceptional_shifts() {
        for n in [3, 4, 5, 6, 8] {
            let a = cyclic(n);
            let plain = HqrOptions {
                max_iter: 1000,
                exceptional_shifts: false,
            };
            assert!(
                eigenvalues(&a, plain).is_none(),
                "n {n}: plain Francis QR should stall on the cyclic permutation"
            );
            let e = eigenvalues(&a, HqrOptions::capped(30 * n))
                .unwrap_or_else(|| panic!("n {n}: did not converge with exceptional shifts"));
            let d = set_distance(&e, &roots_of_unity(n));
            assert!(d < 1e-12, "n {n}: {e:?} distance {d:.3e}");
        }
    }

    /// Two equal rotation blocks and their orthogonal rotation: a repeated
    /// complex pair on the unit circle.
    #[test]
    fn repeated_complex_pairs() {
        let (c, s) = (0.6, 0.8);
        let mut b = DMatrix::zeros(4, 4);
        for k in [0, 2] {
            b[(k, k)] = c;
            b[(k, k + 1)] = -s;
            b[(k + 1, k)] = s;
            b[(k + 1, k + 1)] = c;
        }
        let want = [
            Complex::new(c, s),
            Complex::new(c, -s),
            Complex::new(c, s),
            Complex::new(c, -s),
        ];
        for a in [b.clone(), rotate(&b, 3)] {
            let e = eigenvalues(&a, HqrOptions::capped(120)).unwrap();
            // Semisimple double eigenvalue of a normal matrix: well conditioned.
            let d = set_distance(&e, &want);
            assert!(d < 1e-12, "{e:?} distance {d:.3e}");
        }
    }

    /// Jordan blocks (defective): a k-fold eigenvalue of a k × k block moves by
    /// about (ε‖A‖)^(1/k) under a backward error ε‖A‖.
    #[test]
    fn jordan_blocks() {
        for k in [2usize, 3, 4, 6] {
            for lambda in [-1.0, 0.0, 0.5] {
                let j = DMatrix::from_fn(k, k, |r, c| {
                    if r == c {
                        lambda
                    } else {
                        f64::from(u8::from(c == r + 1))
                    }
                });
                let a = rotate(&j, k as u64);
                let e = eigenvalues(&a, HqrOptions::capped(30 * k)).unwrap();
                let norm = frobenius(&a);
                let tol = 4.0 * (64.0 * k as f64 * f64::EPSILON * norm).powf(1.0 / k as f64);
                let d = set_distance(&e, &vec![Complex::new(lambda, 0.0); k]);
                assert!(
                    d <= tol,
                    "J{k}({lambda}): {e:?} distance {d:.3e} > {tol:.3e}"
                );
                // The mean of a defective cluster is well conditioned.
                let mean: Complex<f64> = e.iter().sum::<Complex<f64>>() / k as f64;
                assert!((mean - lambda).norm() < 1e-12 * (1.0 + norm), "{mean}");
            }
        }
    }

    /// Companion matrices with repeated roots (Jordan structure, and an
    /// ill-conditioned Vandermonde basis).
    #[test]
    fn companion_matrices_with_repeated_roots() {
        let cases: [(&[f64], f64); 4] = [
            (&[-1.0; 4], 1e-3),
            (&[-1.0, -1.0, -2.0, -2.0], 1e-6),
            (&[-1.0; 6], 2e-2),
            (&[-0.5, -0.5, -0.5, -3.0, -3.0], 1e-4),
        ];
        for (roots, tol) in cases {
            let a = companion(roots);
            let e = eigenvalues(&a, HqrOptions::capped(30 * roots.len()))
                .unwrap_or_else(|| panic!("companion {roots:?} did not converge"));
            let want: Vec<Complex<f64>> = roots.iter().map(|&r| Complex::new(r, 0.0)).collect();
            let d = set_distance(&e, &want);
            assert!(d <= tol, "companion {roots:?}: {e:?} distance {d:.3e}");
            // nalgebra agrees within the same tolerance where it converges.
            if let Some(theirs) = nalgebra_eigs(&a) {
                assert!(set_distance(&e, &theirs) <= 2.0 * tol);
            }
        }
    }

    /// Uniformly scaled matrices keep relative accuracy over the whole exponent
    /// range (no overflow in the shifts or reflectors, no underflow to a wrong
    /// real double root), and a graded matrix is exact after balancing.
    #[test]
    fn badly_scaled_matrices() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let b = DMatrix::from_fn(6, 6, |_, _| rng.random_range(-1.0..1.0));
        let base = eigenvalues(&b, opts()).unwrap();
        for scale in [1e-300, 1e-170, 1e-30, 1e30, 1e170, 1e300] {
            let e = eigenvalues(&(&b * scale), opts()).unwrap();
            let scaled: Vec<Complex<f64>> = base.iter().map(|z| z * scale).collect();
            let d = set_distance(&e, &scaled) / scale;
            assert!(d < 1e-12, "scale {scale:e}: relative distance {d:.3e}");
        }
        // D B D⁻¹ with D = diag(1e-12 … 1e12): entries from 1e-24 to 1e24.
        let dg = [1e-12, 1e-6, 1.0, 1e3, 1e6, 1e12];
        let mut graded = DMatrix::from_fn(6, 6, |i, j| b[(i, j)] * dg[i] / dg[j]);
        nalgebra::linalg::balancing::balance_parlett_reinsch(&mut graded);
        let e = eigenvalues(&graded, opts()).unwrap();
        let d = set_distance(&e, &base);
        assert!(d < 1e-10, "graded, balanced: distance {d:.3e}");
    }

    #[test]
    fn small_special_and_capped_cases() {
        // Empty, 1×1, 2×2 need no iteration at all.
        assert_eq!(eigenvalues(&DMatrix::zeros(0, 0), opts()), Some(vec![]));
        let one = DMatrix::from_element(1, 1, -3.0);
        assert_eq!(
            eigenvalues(&one, HqrOptions::capped(0)),
            Some(vec![Complex::new(-3.0, 0.0)])
        );
        let rot = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, -1.0, 0.0]);
        let e = eigenvalues(&rot, HqrOptions::capped(0)).unwrap();
        assert!(set_distance(&e, &[Complex::new(0.0, 1.0), Complex::new(0.0, -1.0)]) < 1e-15);
        // [[0,1],[1,0]] (real pair ±1 with equal diagonal).
        let swap = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 1.0, 0.0]);
        let e = eigenvalues(&swap, HqrOptions::capped(0)).unwrap();
        assert!(set_distance(&e, &[Complex::new(1.0, 0.0), Complex::new(-1.0, 0.0)]) < 1e-15);
        // The zero matrix deflates at once.
        let e = eigenvalues(&DMatrix::zeros(5, 5), HqrOptions::capped(0)).unwrap();
        assert!(e.iter().all(|z| *z == Complex::new(0.0, 0.0)));
        // A general 6×6 needs several iterations: a cap of 1 is `None`.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let a = DMatrix::from_fn(6, 6, |_, _| rng.random_range(-1.0..1.0));
        assert!(eigenvalues(&a, HqrOptions::capped(1)).is_none());
        assert!(eigenvalues(&a, HqrOptions::capped(180)).is_some());
        // Not finite: `None`.
        let mut bad = a.clone();
        bad[(2, 3)] = f64::NAN;
        assert!(eigenvalues(&bad, opts()).is_none());
        bad[(2, 3)] = f64::INFINITY;
        assert!(eigenvalues(&bad, opts()).is_none());
    }

    /// The real shift of LAPACK's `dlanv2` keeps a close real pair real, and a
    /// complex pair of a non-normal block gets the right modulus.
    #[test]
    fn lanv2_standardises_two_by_two_blocks() {
        let (r1, i1, r2, i2) = lanv2(1.0, 1e-9, 1e-9, 1.0);
        assert_eq!((i1, i2), (0.0, 0.0));
        assert!((r1 - (1.0 + 1e-9)).abs() < 1e-15 && (r2 - (1.0 - 1e-9)).abs() < 1e-15);
        let (r1, i1, r2, i2) = lanv2(-1.0, 4.0, -1.0, -1.0);
        assert!((r1 + 1.0).abs() < 1e-15 && (r2 + 1.0).abs() < 1e-15);
        assert!((i1 - 2.0).abs() < 1e-15 && (i2 + 2.0).abs() < 1e-15);
        let (r1, i1, r2, i2) = lanv2(2.0, 3.0, 0.0, -1.0);
        assert_eq!((r1, i1, r2, i2), (2.0, 0.0, -1.0, 0.0));
        let (r1, _, r2, _) = lanv2(2.0, 0.0, 3.0, -1.0);
        assert_eq!((r1, r2), (-1.0, 2.0));
    }
}
