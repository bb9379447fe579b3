// modal_form.wgsl — exact band integrals of a point's PSD by partial
// fractions, for the ride kernel (pasted where frequency_response.wgsl says
// `//#include modal_form.wgsl`, after parametric_system.wgsl).
//
// CPU twin: src/eval/modal.rs
//
// Why it exists: band mean squares, the W_k-weighted mean square and the
// peak's derivatives are integrals and derivatives of a rational function
// with known poles, which have closed forms: where the point's eigenvectors
// are well conditioned no quadrature node is needed. This is the kernel form
// of src/eval/modal.rs (its doc derives every formula; the names match):
// on the real Schur form T = Zᵀ H Z (francis_qr.wgsl), with b = Zᵀ d and
// the accel rows c_i,
//
//   y_i(s) = Σ_k r_ik/(s − λ_k),  r_ik = (c_i v_k)(w_k b)/(w_k v_k)
//   ∫_{ω1}^{ω2} |y_i(jω)|² dω = Σ_k Re[ρ_ik (−j) ΔE_k],  ρ_ik = r_ik·y_i(−λ_k)
//
// v_k, w_k right and left eigenvectors of T (back and forward substitution
// from their diagonal block, pivots floored at ε·max|t| as dtrevc), a complex
// pair carried by its eigenvalue with Im λ > 0 and counted twice. The ride
// kernel takes these values only where (a) Σ_k Re ρ_ik reproduces its
// Lyapunov value c_i X c_iᵀ to modal_agreement() and (b) every integral passes
// the guard modal_guard_eps()·κ·Σ|ρΔE| ≤ modal_tolerance()·|∫|; otherwise it
// runs its quadrature. ln and atan are written out (SPIR-V's GLSL.std.450
// Log and Atan2 are 16/32-bit only), so f32 and f64 run the same code.

// The CPU's LYAPUNOV_AGREEMENT, TOLERANCE (1e-9) and GUARD_EPS (1e-13 ≈ 450 ε
// in f64), in units of the kernel's ε where that is coarser (f32: 1.2e-3,
// 5.4e-5).
// (Functions, not constants: naga does not fold f64 products in constants.)
fn modal_agreement() -> REAL {
    return max(REAL(1e-9), REAL(1e4) * EPS);
}

fn modal_tolerance() -> REAL {
    return max(REAL(1e-9), REAL(1e4) * EPS);
}

fn modal_guard_eps() -> REAL {
    return REAL(450.0) * EPS;
}

const MODAL_MAX_NEWTON: u32 = 60u;
const MAX_CASCADE: u32 = N + 8u;     // the point's poles and the weighting's

alias CPLX = vec2<REAL>;

var<private> mt: array<array<REAL, N>, N>;      // T
var<private> mf_lam: array<CPLX, N>;            // one pole per real eigenvalue / pair
var<private> mf_pair: array<bool, N>;
var<private> mf_np: u32;
var<private> mf_res: array<array<CPLX, N>, NA>; // r_ik (accel outputs)
var<private> mf_rho: array<array<CPLX, N>, NA>; // ρ_ik
var<private> mf_kappa: REAL;

fn cmul(a: CPLX, b: CPLX) -> CPLX {
    return CPLX(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

fn cconj(a: CPLX) -> CPLX {
    return CPLX(a.x, -a.y);
}

fn cabs2(a: CPLX) -> REAL {
    return a.x * a.x + a.y * a.y;
}

// a/b, scaled so that |b|² neither overflows nor underflows.
fn cdiv(a: CPLX, b: CPLX) -> CPLX {
    let s = max(abs(b.x), abs(b.y));
    let bs = b / s;
    let d = bs.x * bs.x + bs.y * bs.y;
    return CPLX(a.x * bs.x + a.y * bs.y, a.y * bs.x - a.x * bs.y) / (d * s);
}

// ln(1 + x) for x > −1: 2 atanh(u), u = x/(2 + x), by its series to u^25
// where |u| ≤ 0.172 (the range of real_ln's), else real_ln(1 + x).
fn real_log1p(x: REAL) -> REAL {
    let u = x / (REAL(2.0) + x);
    if (abs(u) > REAL(0.1716)) {
        return real_ln(REAL(1.0) + x);
    }
    let u2 = u * u;
    var t = REAL(1.0) / REAL(25.0);
    for (var j = 23; j >= 1; j = j - 2) {
        t = REAL(1.0) / REAL(j) + u2 * t;
    }
    return REAL(2.0) * u * t;
}

// atan t for |t| ≤ 1: two halvings t ← t/(1 + √(1 + t²)) (|t| ≤ tan(π/16)),
// then the series to t^25 (relative error below 1e-17 there).
fn real_atan_unit(t0: REAL) -> REAL {
    let t1 = t0 / (REAL(1.0) + sqrt(REAL(1.0) + t0 * t0));
    let t = t1 / (REAL(1.0) + sqrt(REAL(1.0) + t1 * t1));
    let s = t * t;
    var p = REAL(1.0) / REAL(25.0);
    for (var j = 23; j >= 1; j = j - 2) {
        p = REAL(1.0) / REAL(j) - s * p;
    }
    return REAL(4.0) * t * p;
}

// atan2(y, x) for y > 0, in (0, π) (π/2 in two parts).
fn real_atan2_upper(y: REAL, x: REAL) -> REAL {
    let pio2_hi = REAL(1.5707963267948966);
    let pio2_lo = REAL(6.123233995736766e-17);
    if (x >= y) {
        return real_atan_unit(y / x);
    }
    if (-x >= y) {
        return (REAL(2.0) * pio2_hi - real_atan_unit(y / -x)) + REAL(2.0) * pio2_lo;
    }
    return (pio2_hi - real_atan_unit(x / y)) + pio2_lo;
}

// ΔE = [ln(z + jω) − ln(z − jω)]_{ω1}^{ω2} for Re z > 0 without cancellation
// (modal::log_increment: one log1p of the exact increments, or the log of
// the ratio itself where that is below ½ — an edge next to a lightly damped
// resonance; one atan2).
fn log_increment(z: CPLX, w1_in: REAL, w2_in: REAL) -> CPLX {
    let sc = abs(z.x) + abs(z.y) + abs(w2_in);
    let x = z.x / sc;
    let y = z.y / sc;
    let w1 = w1_in / sc;
    let w2 = w2_in / sc;
    let d = w2 - w1;
    let x2 = x * x;
    let p1 = x2 + (y + w1) * (y + w1);
    let m1 = x2 + (y - w1) * (y - w1);
    let p2 = x2 + (y + w2) * (y + w2);
    let m2 = x2 + (y - w2) * (y - w2);
    let dp = d * (REAL(2.0) * y + w1 + w2);
    let dm = d * (w1 + w2 - REAL(2.0) * y);
    let u = (dp * m1 - p1 * dm) / (p1 * m2);
    var re: REAL;
    if (u > REAL(-0.5)) {
        re = REAL(0.5) * real_log1p(u);
    } else {
        re = REAL(0.5) * real_ln((p2 * m1) / (p1 * m2));
    }
    let a_r = x2 + (y + w1) * (y + w2);
    let b_r = x2 + (y - w1) * (y - w2);
    let im = REAL(2.0) * d * x * (x2 + y * y + w1 * w2);
    return CPLX(re, real_atan2_upper(im, a_r * b_r - d * d * x2));
}

// p, or smin where |p| < smin (dtrevc's perturbation).
fn floor_pivot(p: CPLX, smin: REAL) -> CPLX {
    if (cabs2(p) < smin * smin) {
        return CPLX(smin, REAL(0.0));
    }
    return p;
}

// [[m00, m01], [m10, m11]] y = r by elimination with partial pivoting.
fn solve2(m00_in: CPLX, m01_in: CPLX, m10_in: CPLX, m11_in: CPLX,
          r0_in: CPLX, r1_in: CPLX, smin: REAL) -> array<CPLX, 2> {
    var m00 = m00_in;
    var m01 = m01_in;
    var m10 = m10_in;
    var m11 = m11_in;
    var r0 = r0_in;
    var r1 = r1_in;
    if (cabs2(m10) > cabs2(m00)) {
        m00 = m10_in;
        m01 = m11_in;
        m10 = m00_in;
        m11 = m01_in;
        r0 = r1_in;
        r1 = r0_in;
    }
    let p0 = floor_pivot(m00, smin);
    let mu = cdiv(m10, p0);
    var out: array<CPLX, 2>;
    out[1] = cdiv(r1 - cmul(mu, r0), floor_pivot(m11 - cmul(mu, m01), smin));
    out[0] = cdiv(r0 - cmul(m01, out[1]), p0);
    return out;
}

// (sI − T[..n, ..n]) y = rhs (held in y[..n]), bottom up (modal::solve_upper).
fn modal_solve_upper(s: CPLX, n: u32, y: ptr<function, array<CPLX, N>>, smin: REAL) {
    var skip = false;
    //#unroll
    for (var kk = 0u; kk < N; kk++) {
        let lo = N - 1u - kk;
        let lm = max(lo, 1u) - 1u;
        if (lo < n) {
            if (skip) {
                skip = false;
            } else {
                var r1 = (*y)[lo];
                var r0 = (*y)[lm];
                //#unroll
                for (var j = 0u; j < N; j++) {
                    if (j > lo && j < n) {
                        r1 = r1 + (*y)[j] * mt[lo][j];
                        r0 = r0 + (*y)[j] * mt[lm][j];
                    }
                }
                if (lo > 0u && mt[lo][lm] != REAL(0.0)) {
                    let sol = solve2(s - CPLX(mt[lm][lm], REAL(0.0)), CPLX(-mt[lm][lo], REAL(0.0)),
                                     CPLX(-mt[lo][lm], REAL(0.0)), s - CPLX(mt[lo][lo], REAL(0.0)),
                                     r0, r1, smin);
                    (*y)[lm] = sol[0];
                    (*y)[lo] = sol[1];
                    skip = true;
                } else {
                    (*y)[lo] = cdiv(r1, floor_pivot(s - CPLX(mt[lo][lo], REAL(0.0)), smin));
                }
            }
        }
    }
}

// y (sI − T[first.., first..]) = rhs for a row vector y (held in y[first..]),
// top down (modal::solve_lower).
fn modal_solve_lower(s: CPLX, first: u32, y: ptr<function, array<CPLX, N>>, smin: REAL) {
    var skip = false;
    //#unroll
    for (var k = 0u; k < N; k++) {
        let q = min(k + 1u, N - 1u);
        if (k >= first) {
            if (skip) {
                skip = false;
            } else {
                var r0 = (*y)[k];
                var r1 = (*y)[q];
                //#unroll
                for (var i = 0u; i < N; i++) {
                    if (i >= first && i < k) {
                        r0 = r0 + (*y)[i] * mt[i][k];
                        r1 = r1 + (*y)[i] * mt[i][q];
                    }
                }
                if (k + 1u < N && mt[q][k] != REAL(0.0)) {
                    let sol = solve2(s - CPLX(mt[k][k], REAL(0.0)), CPLX(-mt[q][k], REAL(0.0)),
                                     CPLX(-mt[k][q], REAL(0.0)), s - CPLX(mt[q][q], REAL(0.0)),
                                     r0, r1, smin);
                    (*y)[k] = sol[0];
                    (*y)[q] = sol[1];
                    skip = true;
                } else {
                    (*y)[k] = cdiv(r0, floor_pivot(s - CPLX(mt[k][k], REAL(0.0)), smin));
                }
            }
        }
    }
}

// y_i(s) from the partial fractions.
fn modal_response(i: u32, s: CPLX) -> CPLX {
    var y = CPLX(REAL(0.0), REAL(0.0));
    for (var k = 0u; k < mf_np; k++) {
        let r = mf_res[i][k];
        y = y + cdiv(r, s - mf_lam[k]);
        if (mf_pair[k]) {
            y = y + cdiv(cconj(r), s - cconj(mf_lam[k]));
        }
    }
    return y;
}

// (t_pp, t_p,p+1, t_p+1,p, t_p+1,p+1): the 2 × 2 diagonal block at p
// (clamped at the last row).
fn diagonal_block(p: u32) -> vec4<REAL> {
    var blk = vec4<REAL>(REAL(0.0));
    //#unroll
    for (var j = 0u; j < N; j++) {
        if (j == p) {
            let j1 = min(j + 1u, N - 1u);
            blk = vec4<REAL>(mt[j][j], mt[j][j1], mt[j1][j], mt[j1][j1]);
        }
    }
    return blk;
}

// An eigenvector (u0, u1) of [[a, b], [c, d]] for its eigenvalue lam: from
// the first row, (b, λ − a), or the second, (λ − d, c), whichever is longer.
fn block_eigenvector(a: REAL, b: REAL, c: REAL, d: REAL, lam: CPLX) -> array<CPLX, 2> {
    let r0 = CPLX(b, REAL(0.0));
    let r1 = lam - CPLX(a, REAL(0.0));
    let s0 = lam - CPLX(d, REAL(0.0));
    let s1 = CPLX(c, REAL(0.0));
    if (cabs2(s0) + cabs2(s1) > cabs2(r0) + cabs2(r1)) {
        return array<CPLX, 2>(s0, s1);
    }
    return array<CPLX, 2>(r0, r1);
}

// The eigenvectors of the diagonal block at p for eigenvalue lam (two: a
// 2 × 2 block), then the residues of every accel output; false if the pair
// is degenerate or anything is not finite.
fn modal_pole(p: u32, lam: CPLX, two: bool, b: ptr<function, array<REAL, N>>,
              c: ptr<function, array<array<REAL, N>, M>>, smin: REAL) -> bool {
    var v: array<CPLX, N>;
    var w: array<CPLX, N>;
    let blk = diagonal_block(p);
    let a = blk.x;
    let bb = blk.y;
    let cc = blk.z;
    let d = blk.w;
    // The block's own components: (B − λI)u = 0 and w(B − λI) = 0 (the
    // left vector is the right one of Bᵀ).
    var u = array<CPLX, 2>(CPLX(REAL(1.0), REAL(0.0)), CPLX(REAL(0.0), REAL(0.0)));
    var g = u;
    if (two) {
        u = block_eigenvector(a, bb, cc, d, lam);
        g = block_eigenvector(a, cc, bb, d, lam);
    }
    let u0 = u[0];
    let u1 = u[1];
    let g0 = g[0];
    let g1 = g[1];
    let q = select(p, p + 1u, two);
    //#unroll
    for (var i = 0u; i < N; i++) {
        v[i] = CPLX(REAL(0.0), REAL(0.0));
        w[i] = CPLX(REAL(0.0), REAL(0.0));
        //#unroll
        for (var j = 0u; j < N; j++) {
            if (j == p) {
                if (i < p) {
                    v[i] = u0 * mt[i][j] + u1 * mt[i][min(j + 1u, N - 1u)] * select(REAL(0.0), REAL(1.0), two);
                }
                if (i > q) {
                    w[i] = g0 * mt[j][i] + g1 * mt[min(j + 1u, N - 1u)][i] * select(REAL(0.0), REAL(1.0), two);
                }
            }
        }
        if (i == p) {
            v[i] = u0;
            w[i] = g0;
        }
        if (two && i == q) {
            v[i] = u1;
            w[i] = g1;
        }
    }
    modal_solve_upper(lam, p, &v, smin);
    modal_solve_lower(lam, q + 1u, &w, smin);
    var wv = CPLX(REAL(0.0), REAL(0.0));
    var wb = CPLX(REAL(0.0), REAL(0.0));
    var nv = REAL(0.0);
    var nw = REAL(0.0);
    //#unroll
    for (var j = 0u; j < N; j++) {
        wv = wv + cmul(w[j], v[j]);
        wb = wb + w[j] * (*b)[j];
        nv = nv + cabs2(v[j]);
        nw = nw + cabs2(w[j]);
    }
    let wv_norm = sqrt(cabs2(wv));
    let kappa = sqrt(nv * nw) / wv_norm;
    if (!(is_finite_real(kappa) && wv_norm > REAL(0.0) && lam.x < REAL(0.0))) {
        return false;
    }
    let k = mf_np;
    mf_lam[k] = lam;
    mf_pair[k] = two && lam.y > REAL(0.0);
    mf_kappa = max(mf_kappa, kappa);
    let scale = cdiv(wb, wv);
    //#unroll
    for (var i = 0u; i < NA; i++) {
        var cv = CPLX(REAL(0.0), REAL(0.0));
        //#unroll
        for (var j = 0u; j < N; j++) {
            cv = cv + v[j] * (*c)[min(i, M - 1u)][j];
        }
        mf_res[i][k] = cmul(cv, scale);
    }
    mf_np = mf_np + 1u;
    return true;
}

// The partial fractions of the accel outputs of T (in mt), b, c; false
// where an eigenvector pair is degenerate or anything is not finite.
fn modal_form(b: ptr<function, array<REAL, N>>, c: ptr<function, array<array<REAL, N>, M>>) -> bool {
    var tmax = REAL(0.0);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            tmax = max(tmax, abs(mt[i][j]));
        }
    }
    let smin = max(EPS * tmax, REAL(1.0) / HUGE);
    mf_np = 0u;
    mf_kappa = REAL(1.0);
    var ok = true;
    var p = 0u;
    loop {
        if (p >= N || !ok) {
            break;
        }
        let blk = diagonal_block(p);
        let a = blk.x;
        let bb = blk.y;
        let cc = blk.z;
        let d = blk.w;
        let two = p + 1u < N && cc != REAL(0.0);
        if (two) {
            let half = REAL(0.5) * (a - d);
            let disc = half * half + bb * cc;
            let mean = REAL(0.5) * (a + d);
            if (disc < REAL(0.0)) {
                ok = modal_pole(p, CPLX(mean, sqrt(-disc)), true, b, c, smin);
            } else {
                let r = sqrt(disc);
                ok = modal_pole(p, CPLX(mean + r, REAL(0.0)), true, b, c, smin)
                    && modal_pole(p, CPLX(mean - r, REAL(0.0)), true, b, c, smin);
            }
            p = p + 2u;
        } else {
            ok = modal_pole(p, CPLX(a, REAL(0.0)), false, b, c, smin);
            p = p + 1u;
        }
    }
    if (!ok) {
        return false;
    }
    for (var i = 0u; i < NA; i++) {
        for (var k = 0u; k < mf_np; k++) {
            let rho = cmul(mf_res[i][k], modal_response(i, -mf_lam[k]));
            mf_rho[i][k] = rho;
            ok = ok && is_finite_real(rho.x) && is_finite_real(rho.y)
                && is_finite_real(mf_res[i][k].x) && is_finite_real(mf_res[i][k].y);
        }
    }
    return ok;
}

// Σ_k Re ρ_ik (pairs twice) = c_i X c_iᵀ.
fn modal_total(i: u32) -> REAL {
    var t = REAL(0.0);
    for (var k = 0u; k < mf_np; k++) {
        t = t + select(REAL(1.0), REAL(2.0), mf_pair[k]) * mf_rho[i][k].x;
    }
    return t;
}

// ∫_{ω1}^{ω2} |y_i(jω)|² dω for every accel output into out; false where
// the guard fails for one of them.
fn modal_band(w1: REAL, w2: REAL, out: ptr<function, array<REAL, NA>>) -> bool {
    var inc: array<CPLX, N>;
    for (var k = 0u; k < mf_np; k++) {
        inc[k] = log_increment(-mf_lam[k], w1, w2);
    }
    var ok = true;
    for (var i = 0u; i < NA; i++) {
        var sum = REAL(0.0);
        var mag = REAL(0.0);
        for (var k = 0u; k < mf_np; k++) {
            let wt = select(REAL(1.0), REAL(2.0), mf_pair[k]);
            let r = mf_rho[i][k];
            let e = inc[k];
            sum = sum + wt * (r.x * e.y + r.y * e.x);
            mag = mag + wt * sqrt(cabs2(r) * cabs2(e));
        }
        ok = ok && is_finite_real(sum) && is_finite_real(mag)
            && modal_guard_eps() * mf_kappa * mag <= modal_tolerance() * abs(sum);
        (*out)[i] = sum;
    }
    return ok;
}

// W(s) from the uploaded biquads (coefficients of powers of x = s/ωs = jf).
fn weighting_at(s: CPLX) -> CPLX {
    let x = s / data[P.d_consts];
    var g = CPLX(REAL(1.0), REAL(0.0));
    for (var q = 0u; q < P.n_wk; q++) {
        let o = P.d_wk + 6u * q;
        let num = cmul(x * data[o + 2u] + CPLX(data[o + 1u], REAL(0.0)), x) + CPLX(data[o], REAL(0.0));
        let den = cmul(x * data[o + 5u] + CPLX(data[o + 4u], REAL(0.0)), x) + CPLX(data[o + 3u], REAL(0.0));
        g = cmul(g, cdiv(num, den));
    }
    return g;
}

// ∫_{ω1}^{ω2} |W(jω)|²|y_i(jω)|² dω for every accel output (the cascade's
// poles: the point's, residues r_ik W(λ_k), and the weighting's uploaded
// poles and residues, residues Res(W, p) y_i(p)); false where the guard
// fails for one of them.
fn modal_weighted(w1: REAL, w2: REAL, out: ptr<function, array<REAL, NA>>) -> bool {
    var lam: array<CPLX, MAX_CASCADE>;
    var pair: array<bool, MAX_CASCADE>;
    var inc: array<CPLX, MAX_CASCADE>;
    var w_pole: array<CPLX, MAX_CASCADE>;   // W(λ) for the point's, Res(W, p) for the weighting's
    var w_mirror: array<CPLX, MAX_CASCADE>;
    let n = mf_np;
    let total = n + P.n_wpoles;
    for (var k = 0u; k < total; k++) {
        if (k < n) {
            lam[k] = mf_lam[k];
            pair[k] = mf_pair[k];
            w_pole[k] = weighting_at(lam[k]);
        } else {
            let o = P.d_wpoles + 5u * (k - n);
            lam[k] = CPLX(data[o], data[o + 1u]);
            pair[k] = data[o + 2u] != REAL(0.0);
            w_pole[k] = CPLX(data[o + 3u], data[o + 4u]);
        }
        inc[k] = log_increment(-lam[k], w1, w2);
        w_mirror[k] = weighting_at(-lam[k]);
    }
    var ok = true;
    for (var i = 0u; i < NA; i++) {
        var sum = REAL(0.0);
        var mag = REAL(0.0);
        for (var k = 0u; k < total; k++) {
            var res = w_pole[k];
            if (k < n) {
                res = cmul(mf_res[i][k], w_pole[k]);
            } else {
                res = cmul(w_pole[k], modal_response(i, lam[k]));
            }
            let r = cmul(cmul(res, w_mirror[k]), modal_response(i, -lam[k]));
            let e = inc[k];
            let wt = select(REAL(1.0), REAL(2.0), pair[k]);
            sum = sum + wt * (r.x * e.y + r.y * e.x);
            mag = mag + wt * sqrt(cabs2(r) * cabs2(e));
        }
        ok = ok && is_finite_real(sum) && is_finite_real(mag)
            && modal_guard_eps() * mf_kappa * mag <= modal_tolerance() * abs(sum);
        (*out)[i] = sum;
    }
    return ok;
}

// (G, G', G'') of G(ω) = |y_i(jω)|²: with u = 1/(jω − λ), y' = −j Σ r u²,
// y'' = −2 Σ r u³ (modal::psd_derivatives).
fn modal_psd_derivatives(i: u32, w: REAL) -> vec3<REAL> {
    let s = CPLX(REAL(0.0), w);
    var y = CPLX(REAL(0.0), REAL(0.0));
    var y1 = CPLX(REAL(0.0), REAL(0.0));
    var y2 = CPLX(REAL(0.0), REAL(0.0));
    for (var k = 0u; k < mf_np; k++) {
        for (var cj = 0u; cj < 2u; cj++) {
            if (cj == 0u || mf_pair[k]) {
                var r = mf_res[i][k];
                var l = mf_lam[k];
                if (cj == 1u) {
                    r = cconj(r);
                    l = cconj(l);
                }
                let u = cdiv(CPLX(REAL(1.0), REAL(0.0)), s - l);
                let ru = cmul(r, u);
                let ru2 = cmul(ru, u);
                y = y + ru;
                y1 = y1 + ru2;
                y2 = y2 + cmul(ru2, u);
            }
        }
    }
    y1 = CPLX(y1.y, -y1.x);   // × (−j)
    y2 = y2 * REAL(-2.0);
    let g1 = REAL(2.0) * (y.x * y1.x + y.y * y1.y);
    let g2 = REAL(2.0) * (cabs2(y1) + y.x * y2.x + y.y * y2.y);
    return vec3<REAL>(cabs2(y), g1, g2);
}

// The maximiser of |y_i(jω)|² in [a, b] near x0 by Newton's method on G',
// safeguarded by bisection on its sign (modal::refine_max); (x, 1) or
// (x, 0) where G' or G'' is not finite.
fn modal_refine_max(i: u32, a_in: REAL, b_in: REAL, x0: REAL) -> vec2<REAL> {
    var a = a_in;
    var b = b_in;
    var x = x0;
    let tol = max(REAL(1e-13), REAL(8.0) * EPS);
    for (var it = 0u; it < MODAL_MAX_NEWTON; it++) {
        let g = modal_psd_derivatives(i, x);
        if (!(is_finite_real(g.y) && is_finite_real(g.z))) {
            return vec2<REAL>(x, REAL(0.0));
        }
        if (g.y > REAL(0.0)) {
            a = x;
        } else {
            b = x;
        }
        let newton = x - g.y / g.z;
        var next = REAL(0.5) * (a + b);
        if (g.z < REAL(0.0) && newton > a && newton < b) {
            next = newton;
        }
        let step = abs(next - x);
        x = next;
        if (step <= tol * abs(x) || b - a <= tol * abs(x)) {
            break;
        }
    }
    return vec2<REAL>(x, REAL(1.0));
}
