// parametric_system.wgsl — shared by every sweep kernel (the loader pastes it
// where a kernel says `//#include parametric_system.wgsl`).
//
// CPU twin: src/family/parametric.rs, src/family/program.rs
//
// Why it exists: every kernel must form the same system S(p) = [A; C] from the
// uploaded ParametricSystem and the point's parameters, on the device, with no
// per-point matrices uploaded; and every kernel needs the same balancing and
// Householder Hessenberg reduction. One copy of that code lives here.
//
// Precision and sizes are substituted by the loader (src/eval/gpu/shader.rs):
// the six lines below (and `const WG` further down) are replaced verbatim, so
// keep them exactly as written.
// Sizes are compile-time so that every loop over states has constant bounds,
// and every such loop is marked `//#unroll`: the loader replaces it by one
// block per index value (`{ let k: u32 = 3u; … }`). Drivers unroll only small
// loops; a matrix indexed by a loop variable that stays a loop is kept in
// scratch memory and every access becomes a per-lane gather (5–10× slower on
// llvmpipe). Unrolled, all matrix indices are constants and the 8×8 matrices
// live in registers. Loops over run-time counts (parameters, terms,
// frequencies) stay loops and index only small uniform tables.
alias REAL = f32;
const N: u32 = 8u;
const M: u32 = 8u;
const NA: u32 = 8u;
const EPS: REAL = REAL(1.1920928955078125e-7);
const HUGE: REAL = REAL(3.0e38);

const MAX_VARS: u32 = 64u;
const MAX_DELTAS: u32 = 65u;     // δ_0 = 1 and one per parameter
const MAX_ENTRIES: u32 = (N + M + 1u) * N;   // [A; C], then the noise column d
const WG: u32 = 64u;

// Per-dispatch parameters (mirrors `Params` in src/eval/gpu/buffers.rs).
struct Params {
    count: u32,        // points in this dispatch
    row_width: u32,    // invocations per dispatch row: x-workgroups × WG
    mode: u32,         // 0 = grid, 1 = samples
    n_vars: u32,
    n_terms: u32,
    n_axes: u32,
    stride: u32,       // record length (REAL values per point)
    max_iter: u32,     // QR iteration cap
    flags: u32,        // bit 0 eigenvalue columns, 1 accel, 2 iso, 3 scratch, 4 weighted rms, 5 weighting poles
    eig_off: u32,
    scratch_len: u32,  // per-point workspace after the dispatch's records
    n_seg: u32,        // quadrature segments
    n_judged: u32,
    rms_off: u32,
    peak_off: u32,
    peak_freq_off: u32,
    iso_off: u32,
    wk_off: u32,
    n_tiers: u32,
    n_wk: u32,         // weighting biquads
    n_extra_poles: u32,
    peak_iters: u32,   // golden-section steps
    n_lyap: u32,       // N(N+1)/2, run-time so that Mesa does not unroll those loops
    n_accel: u32,      // NA, run-time (as n_lyap)
    // offsets into `data` (REAL)
    d_nominal: u32,
    d_noise: u32,
    d_centre: u32,
    d_coef: u32,
    d_axis: u32,       // per axis: lo, hi, then 32 powers q^(2^b) (log axes)
    d_grid_nominal: u32,
    d_seg: u32,        // per segment: lo, hi (Hz)
    d_ms_scale: u32,   // per output: psd_scale·π/omega_scale
    d_psd_scale: u32,
    d_limit: u32,      // limit of each judged band
    d_tier_alpha_sq: u32, // per tier: squared semi-major axis threshold α_n²; then the peak-search tier's
    d_wk: u32,         // weighting biquads: n0 n1 n2 d0 d1 d2 in powers of jf
    d_extra_poles: u32,// (|Re|, |Im|) Hz per weighting pole
    d_consts: u32,     // omega_scale, peak lo, peak hi, weighted-rms unit factor, W_k lo, hi (Hz)
    // offsets into `index` (u32)
    i_varmap: u32,     // 0 = identity, 1 = reciprocal
    i_terms: u32,      // entry, variable bits 0–31, bits 32–63 per term
    i_axes: u32,       // param, steps, log, base digit per axis
    i_seg: u32,        // per segment: band (0xFFFF none) | weighted<<16 | peak<<17
    i_tiers: u32,      // per tier: n, data offset of nodes (weights follow); then the peak-search tier
    n_programs: u32,   // expression programs (src/family/program.rs)
    i_programs: u32,   // per program: target entry, first op, op count
    i_ops: u32,        // operations: code | arg << 8
    d_prog_consts: u32,// program constants
    n_wpoles: u32,     // the weighting's poles in partial fractions (flags bit 5)
    d_wpoles: u32,     // per pole: Re, Im, pair (0/1), residue Re, Im (s = jω̃)
    d_band_edges: u32, // per judged band: lo, hi (Hz)
    pad4: u32,
}

const AXIS_DATA: u32 = 34u;

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> data: array<REAL>;
@group(0) @binding(2) var<storage, read> index: array<u32>;
@group(0) @binding(3) var<storage, read> samples: array<REAL>;
@group(0) @binding(4) var<storage, read_write> records: array<REAL>;

// Linear point index of this invocation within the dispatch (2-D dispatch
// keeps each dimension ≤ 65535 workgroups).
fn local_index(gid: vec3<u32>) -> u32 {
    return gid.y * P.row_width + gid.x;
}

// Start of point `local`'s workspace in `records` (after the dispatch's
// records): 2N eigenvalues, then the ride kernel's Lyapunov system.
fn workspace(local: u32) -> u32 {
    return P.count * P.stride + local * P.scratch_len;
}

// Value of grid axis `a` at step j:
//   linear: lo + (hi − lo)·j/(s − 1);   log: lo·q^j, q = (hi/lo)^(1/(s−1)),
// q^j by binary powering from the uploaded q^(2^b) (no exp/log: f64 exp is
// unreliable on Vulkan); the first and last steps are lo and hi exactly.
fn axis_value(a: u32, j: u32) -> REAL {
    let base = P.d_axis + a * AXIS_DATA;
    let ia = P.i_axes + a * 4u;
    let steps = index[ia + 1u];
    let lo = data[base];
    let hi = data[base + 1u];
    if (j == 0u || steps <= 1u) {
        return lo;
    }
    if (j >= steps - 1u) {
        return hi;
    }
    if (index[ia + 2u] == 0u) {
        return lo + (hi - lo) * (REAL(j) / REAL(steps - 1u));
    }
    var v = lo;
    var rest = j;
    for (var b = 0u; b < 32u; b++) {
        if (rest == 0u) {
            break;
        }
        if ((rest & 1u) != 0u) {
            v = v * data[base + 2u + b];
        }
        rest = rest >> 1u;
    }
    return v;
}

// δ_0 = 1, δ_k = z_k − z̄_k with z = p or 1/p, for point `local` of the chunk.
// Grid: the chunk's first point has mixed-radix digits `base` (uploaded once per
// chunk); adding `local` with carries gives this point's digits (axis 0 fastest).
fn point_deltas(local: u32, delta: ptr<function, array<REAL, MAX_DELTAS>>) {
    var p: array<REAL, MAX_VARS>;
    if (P.mode == 0u) {
        for (var k = 0u; k < P.n_vars; k++) {
            p[k] = data[P.d_grid_nominal + k];
        }
        var carry = local;
        for (var a = 0u; a < P.n_axes; a++) {
            let ia = P.i_axes + a * 4u;
            let steps = max(index[ia + 1u], 1u);
            let base = index[ia + 3u];
            var q = carry / steps;
            let r = carry % steps;
            let room = steps - base;
            var j = base + r;
            if (r >= room) {
                j = r - room;
                q = q + 1u;
            }
            carry = q;
            p[index[ia]] = axis_value(a, j);
        }
    } else {
        let row = local * P.n_vars;
        for (var k = 0u; k < P.n_vars; k++) {
            p[k] = samples[row + k];
        }
    }
    (*delta)[0] = REAL(1.0);
    for (var k = 0u; k < P.n_vars; k++) {
        var z = p[k];
        if (index[P.i_varmap + k] != 0u) {
            z = REAL(1.0) / z;
        }
        (*delta)[k + 1u] = z - data[P.d_centre + k];
    }
}

// S = S̄ + Σ_t coef_t Π_{k ∈ V_t} δ_k on the first `entries` entries of
// [A; C; dᵀ] (the noise column d is uploaded right after S̄, so entry
// (N + M)·N + i is d_i), then the expression programs assign theirs.
// Arrays are passed by pointer: a by-value array indexed at run time is copied
// whole at every access by the SPIR-V backend. (The term loop has uniform
// indices: cheap even though they are dynamic.)
// coef_t Π_{k ∈ V_t} δ_k of term t (index: entry, then V_t's bits 0–31 and
// 32–63; δ_k = delta[k + 1]), multiplied from the highest variable down as
// the CPU twin `Term::value` does.
fn term_value(delta: ptr<function, array<REAL, MAX_DELTAS>>, t: u32) -> REAL {
    let it = P.i_terms + 3u * t;
    var x = data[P.d_coef + t];
    for (var w = 1u; w < 3u; w++) {
        var m = index[it + 3u - w];
        let base = 1u + 32u * (2u - w);
        while (m != 0u) {
            let k = firstLeadingBit(m);
            x = x * (*delta)[base + k];
            m = m & ~(1u << k);
        }
    }
    return x;
}

fn form_system(
    delta: ptr<function, array<REAL, MAX_DELTAS>>,
    s: ptr<function, array<REAL, MAX_ENTRIES>>,
    entries: u32,
) {
    for (var e = 0u; e < entries; e++) {
        (*s)[e] = data[P.d_nominal + e];
    }
    for (var t = 0u; t < P.n_terms; t++) {
        let it = P.i_terms + 3u * t;
        let e = index[it];
        if (e < entries) {
            (*s)[e] = (*s)[e] + term_value(delta, t);
        }
    }
    for (var q = 0u; q < P.n_programs; q++) {
        let iq = P.i_programs + 3u * q;
        let dest = index[iq];
        if (dest < entries) {
            (*s)[dest] = run_program(delta, P.i_ops + index[iq + 1u], index[iq + 2u]);
        }
    }
}

// ---- Expression programs (src/family/program.rs has the encoding and the
// CPU twin). A model's entries that are not polynomial in the swept
// parameters are stack programs over p (the family's variables then have
// centre 0, so δ_{k+1} = p_k exactly). WGSL has no f64 exp/ln/sin/cos, so
// they are written out below with the usual reductions; in f32 the same code
// runs in f32.

const PROGRAM_STACK: u32 = 16u;
// Replaced by the loader: false when no program uses a power or a function.
const PROGRAM_MATH: bool = true;

// The top two values live in registers (t0 on top, then t1) and only deeper
// ones in `deep`: every invocation runs the same program, so the branches are
// uniform, and most entries never go deeper than two (a scratch array indexed
// at run time is a per-lane gather on CPU drivers).
fn run_program(delta: ptr<function, array<REAL, MAX_DELTAS>>, first: u32, len: u32) -> REAL {
    var deep: array<REAL, PROGRAM_STACK>;
    var t0 = REAL(0.0);
    var t1 = REAL(0.0);
    var depth = 0u;
    for (var o = 0u; o < len; o++) {
        let op = index[first + o];
        let code = op & 0xFFu;
        let arg = op >> 8u;
        if (code <= 1u) {
            var v = (*delta)[arg + 1u];
            if (code == 0u) {
                v = data[P.d_prog_consts + arg];
            }
            if (depth >= 2u) {
                deep[depth - 2u] = t1;
            }
            t1 = t0;
            t0 = v;
            depth = depth + 1u;
        } else if (code <= 5u || code == 13u) {
            var r = t1 + t0;
            if (code == 3u) {
                r = t1 - t0;
            } else if (code == 4u) {
                r = t1 * t0;
            } else if (code == 5u) {
                r = t1 / t0;
            } else if (PROGRAM_MATH && code == 13u) {
                r = real_pow(t1, t0);
            }
            t0 = r;
            depth = depth - 1u;
            if (depth >= 2u) {
                t1 = deep[depth - 2u];
            }
        } else {
            var r = -t0;
            if (code == 8u) {
                r = sqrt(t0); // native in f32 and f64: never behind PROGRAM_MATH
            } else if (!PROGRAM_MATH) {
                // NEG is the only unary operation left.
            } else if (code == 7u) {
                r = real_powi(t0, i32(arg) - 64);
            } else if (code == 9u) {
                r = real_exp(t0);
            } else if (code == 10u) {
                r = real_ln(t0);
            } else if (code == 11u) {
                r = real_sin_cos(t0).x;
            } else if (code == 12u) {
                r = real_sin_cos(t0).y;
            }
            t0 = r;
        }
    }
    return t0;
}

// 2^k for |k| ≤ 1100 by binary powering (exact until it over- or underflows).
fn real_pow2(k: i32) -> REAL {
    var base = REAL(2.0);
    if (k < 0) {
        base = REAL(0.5);
    }
    var m = u32(abs(k));
    var r = REAL(1.0);
    for (var b = 0u; b < 11u; b++) {
        if ((m & 1u) != 0u) {
            r = r * base;
        }
        base = base * base;
        m = m >> 1u;
    }
    return r;
}

// x^e for an integer |e| ≤ 64 by repeated squaring (as Rust's powi).
fn real_powi(x: REAL, e: i32) -> REAL {
    var base = x;
    var m = u32(abs(e));
    var r = REAL(1.0);
    for (var b = 0u; b < 7u; b++) {
        if ((m & 1u) != 0u) {
            r = r * base;
        }
        base = base * base;
        m = m >> 1u;
    }
    if (e < 0) {
        r = REAL(1.0) / r;
    }
    return r;
}

// exp(x) = 2^k e^r, r = x − k ln 2 (two-part ln 2), |r| ≤ ln2/2, e^r by its
// Taylor series to r^17 (relative error below 1e-17 there).
fn real_exp(x_in: REAL) -> REAL {
    if (x_in != x_in) {
        return x_in;
    }
    let x = clamp(x_in, REAL(-1100.0), REAL(1100.0));
    let k = floor(x * REAL(1.4426950408889634) + REAL(0.5));
    let r = (x - k * REAL(6.93147180369123816490e-01)) - k * REAL(1.90821492927058770002e-10);
    var t = REAL(1.0);
    for (var j = 17; j >= 1; j--) {
        t = REAL(1.0) + t * r / REAL(j);
    }
    let ki = i32(k);
    let k1 = ki / 2;
    return (t * real_pow2(k1)) * real_pow2(ki - k1);
}

// ln(x) = e ln 2 + ln m, x = m 2^e with m in [√½, √2], ln m = 2 atanh(s),
// s = (m − 1)/(m + 1), |s| ≤ 0.172, by its series to s^25.
fn real_ln(x: REAL) -> REAL {
    if (!(x > REAL(0.0))) {
        let z = x - x;
        if (x == REAL(0.0)) {
            return REAL(-1.0) / z;     // −∞
        }
        return z / z;                  // NaN (x < 0 or NaN)
    }
    if (x - x != REAL(0.0)) {
        return x;                      // +∞
    }
    var m = x;
    var e = 0;
    var pw: array<REAL, 10>;           // 2^(2^b), b = 0..9
    pw[0] = REAL(2.0);
    for (var b = 1u; b < 10u; b++) {
        pw[b] = pw[b - 1u] * pw[b - 1u];
    }
    for (var b = 9; b >= 0; b--) {
        let big = pw[b];
        if (m >= big) {
            m = m / big;
            e = e + (1 << u32(b));
        }
    }
    for (var b = 9; b >= 0; b--) {
        let big = pw[b];
        if (m * big < REAL(1.0)) {
            m = m * big;
            e = e - (1 << u32(b));
        }
    }
    if (m < REAL(0.70710678118654752)) {
        m = m * REAL(2.0);
        e = e - 1;
    } else if (m > REAL(1.4142135623730950)) {
        m = m * REAL(0.5);
        e = e + 1;
    }
    let s = (m - REAL(1.0)) / (m + REAL(1.0));
    let s2 = s * s;
    var t = REAL(1.0) / REAL(25.0);
    for (var j = 23; j >= 1; j = j - 2) {
        t = REAL(1.0) / REAL(j) + s2 * t;
    }
    let fe = REAL(e);
    return fe * REAL(6.93147180369123816490e-01) + (REAL(2.0) * s * t + fe * REAL(1.90821492927058770002e-10));
}

// (sin x, cos x): x = k π/2 + r with a three-part π/2 (accurate for |x| up to
// about 1e6), |r| ≤ π/4, Taylor series to r^21 and r^20, and the quadrant.
fn real_sin_cos(x: REAL) -> vec2<REAL> {
    let k = floor(x * REAL(0.63661977236758134) + REAL(0.5));
    let r = ((x - k * REAL(1.57079632673412561417e+00)) - k * REAL(6.07710050630396597660e-11))
        - k * REAL(2.02226624879595063154e-21);
    let r2 = r * r;
    var sn = REAL(1.0);
    var cs = REAL(1.0);
    for (var j = 10; j >= 1; j--) {
        sn = REAL(1.0) - sn * r2 / REAL((2 * j) * (2 * j + 1));
        cs = REAL(1.0) - cs * r2 / REAL((2 * j - 1) * (2 * j));
    }
    sn = sn * r;
    let q = k - REAL(4.0) * floor(k * REAL(0.25));
    if (q == REAL(1.0)) {
        return vec2<REAL>(cs, -sn);
    } else if (q == REAL(2.0)) {
        return vec2<REAL>(-sn, -cs);
    } else if (q == REAL(3.0)) {
        return vec2<REAL>(-cs, sn);
    }
    return vec2<REAL>(sn, cs);
}

// x^y as the model's expressions evaluate it: an integer |y| ≤ 64 by
// repeated squaring, else exp(y ln x) (NaN for x < 0).
fn real_pow(x: REAL, y: REAL) -> REAL {
    if (floor(y) == y && abs(y) <= REAL(64.0)) {
        return real_powi(x, i32(y));
    }
    return real_exp(y * real_ln(x));
}

// |x| ≤ HUGE and not NaN (comparisons with NaN are false).
fn is_finite_real(x: REAL) -> bool {
    return abs(x) <= HUGE;
}

// Parlett–Reinsch balancing with radix 2 and 2-norms (as nalgebra's
// balance_parlett_reinsch): A ← D⁻¹ A D, returning diag(D). Column i is scaled by
// f and row i by 1/f while that reduces ‖col‖² + ‖row‖² by at least 5 %.
// The norms are formed as m·‖x/m‖ (m = max |x_j|) and compared relative to
// the larger one, so nothing is squared at its own scale: entries of 1e30 and
// 1e-30 side by side (a badly scaled similarity, exactly what balancing is
// for) neither overflow nor underflow in f32.
fn balance(h: ptr<function, array<array<REAL, N>, N>>) -> array<REAL, N> {
    var dsc: array<REAL, N>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        dsc[i] = REAL(1.0);
    }
    for (var sweep = 0u; sweep < 20u; sweep++) {
        var converged = true;
        //#unroll
        for (var i = 0u; i < N; i++) {
            var cm = REAL(0.0);
            var rm = REAL(0.0);
            //#unroll
            for (var j = 0u; j < N; j++) {
                cm = max(cm, abs((*h)[j][i]));
                rm = max(rm, abs((*h)[i][j]));
            }
            if (cm > REAL(0.0) && rm > REAL(0.0)) {
                let icm = REAL(1.0) / cm;
                let irm = REAL(1.0) / rm;
                var c2 = REAL(0.0);
                var r2 = REAL(0.0);
                //#unroll
                for (var j = 0u; j < N; j++) {
                    let x = (*h)[j][i] * icm;
                    let y = (*h)[i][j] * irm;
                    c2 = c2 + x * x;
                    r2 = r2 + y * y;
                }
                let c0 = cm * sqrt(c2);
                let r0 = rm * sqrt(r2);
                var c = c0;
                var r = r0;
                var f = REAL(1.0);
                for (var it = 0u; it < 64u; it++) {
                    if (!(c < r * REAL(0.5))) {
                        break;
                    }
                    c = c * REAL(2.0);
                    r = r * REAL(0.5);
                    f = f * REAL(2.0);
                }
                for (var it = 0u; it < 64u; it++) {
                    if (!(c >= r * REAL(2.0))) {
                        break;
                    }
                    c = c * REAL(0.5);
                    r = r * REAL(2.0);
                    f = f * REAL(0.5);
                }
                // (c² + r²) < 0.95 (c0² + r0²), relative to g = max(c0, r0).
                let ig = REAL(1.0) / max(c0, r0);
                let cs = c * ig;
                let rs = r * ig;
                let c0s = c0 * ig;
                let r0s = r0 * ig;
                if (cs * cs + rs * rs < REAL(0.95) * (c0s * c0s + r0s * r0s)) {
                    converged = false;
                    dsc[i] = dsc[i] * f;
                    let g = REAL(1.0) / f;
                    //#unroll
                    for (var j = 0u; j < N; j++) {
                        (*h)[j][i] = (*h)[j][i] * f;
                        (*h)[i][j] = (*h)[i][j] * g;
                    }
                }
            }
        }
        if (converged) {
            break;
        }
    }
    return dsc;
}

// Householder reduction to upper Hessenberg form, H = Qᵀ A Q with
// Q = P_0 P_1 … P_{N−3}, P_k = I − β v vᵀ (v_{k+1} = 1, Parlett's choice of v_0 so
// that P_k x = ‖x‖ e_1 without cancellation). The same reflectors are applied
// to `b` from the left (b ← Qᵀ b) and to the rows of `c` from the right
// (C ← C Q): the transfer function C (sI − A)⁻¹ b is unchanged.
// Every loop has constant bounds; `i > k` guards fold away after unrolling.
fn hessenberg(
    h: ptr<function, array<array<REAL, N>, N>>,
    b: ptr<function, array<REAL, N>>,
    c: ptr<function, array<array<REAL, N>, M>>,
    with_io: bool,
) {
    //#unroll
    for (var k = 0u; k < N; k++) {
      if (k + 2u < N) {
        let k1 = min(k + 1u, N - 1u);
        var sigma = REAL(0.0);
        //#unroll
        for (var i = 0u; i < N; i++) {
            if (i > k + 1u) {
                sigma = sigma + (*h)[i][k] * (*h)[i][k];
            }
        }
        let x0 = (*h)[k1][k];
        let mu = sqrt(x0 * x0 + sigma);
        var v0 = x0 - mu;
        if (x0 > REAL(0.0)) {
            v0 = -sigma / (x0 + mu);
        }
        var beta = REAL(0.0);
        var inv_v0 = REAL(0.0);
        if (sigma > REAL(0.0)) {
            beta = REAL(2.0) * v0 * v0 / (sigma + v0 * v0);
            inv_v0 = REAL(1.0) / v0;
        }
        var v: array<REAL, N>;
        //#unroll
        for (var i = 0u; i < N; i++) {
            if (i == k + 1u) {
                v[i] = REAL(1.0);
            } else if (i > k + 1u) {
                v[i] = (*h)[i][k] * inv_v0;
            }
        }
        // Left: rows k+1.., columns k+1.. (column k is set exactly below).
        //#unroll
        for (var j = 0u; j < N; j++) {
            if (j > k) {
                var t = REAL(0.0);
                //#unroll
                for (var i = 0u; i < N; i++) {
                    if (i > k) {
                        t = t + v[i] * (*h)[i][j];
                    }
                }
                t = t * beta;
                //#unroll
                for (var i = 0u; i < N; i++) {
                    if (i > k) {
                        (*h)[i][j] = (*h)[i][j] - t * v[i];
                    }
                }
            }
        }
        if (sigma > REAL(0.0)) {
            (*h)[k1][k] = mu;
            //#unroll
            for (var i = 0u; i < N; i++) {
                if (i > k + 1u) {
                    (*h)[i][k] = REAL(0.0);
                }
            }
        }
        // Right: all rows, columns k+1...
        //#unroll
        for (var i = 0u; i < N; i++) {
            var t = REAL(0.0);
            //#unroll
            for (var j = 0u; j < N; j++) {
                if (j > k) {
                    t = t + (*h)[i][j] * v[j];
                }
            }
            t = t * beta;
            //#unroll
            for (var j = 0u; j < N; j++) {
                if (j > k) {
                    (*h)[i][j] = (*h)[i][j] - t * v[j];
                }
            }
        }
        if (with_io) {
            var t = REAL(0.0);
            //#unroll
            for (var i = 0u; i < N; i++) {
                if (i > k) {
                    t = t + v[i] * (*b)[i];
                }
            }
            t = t * beta;
            //#unroll
            for (var i = 0u; i < N; i++) {
                if (i > k) {
                    (*b)[i] = (*b)[i] - t * v[i];
                }
            }
            //#unroll
            for (var r = 0u; r < M; r++) {
                var u = REAL(0.0);
                //#unroll
                for (var j = 0u; j < N; j++) {
                    if (j > k) {
                        u = u + (*c)[r][j] * v[j];
                    }
                }
                u = u * beta;
                //#unroll
                for (var j = 0u; j < N; j++) {
                    if (j > k) {
                        (*c)[r][j] = (*c)[r][j] - u * v[j];
                    }
                }
            }
        }
      }
    }
}
