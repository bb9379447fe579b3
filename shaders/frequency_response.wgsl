// frequency_response.wgsl — ride metrics of one sweep point per invocation
// (runs after closed_loop_eigen.wgsl in the same submission and skips points
// that kernel found not stable; it reads the eigenvalues that kernel left in
// the record's scratch columns).
//
// Why it exists: the ride columns are integrals of the point's PSD, whose
// resonances can be as narrow as 2ζω with ζ = 1e-5. Totals come from the
// Lyapunov equation (exact); band mean squares, the W_k-weighted rms and the
// peak PSD from the pole-placed Gauss–Legendre rule of src/sweep/ride.rs (its
// doc states the rule and the bound), with the tables uploaded by the host.
// Its CPU twin is src/sweep/cpu.rs (nalgebra balancing, Hessenberg and LU),
// compared in tests/gpu_vs_cpu.rs and tests/ride_exact.rs.
//
// Per point:
//   A ← D⁻¹ A D, d ← D⁻¹ d, C ← C D              (balancing)
//   H = Qᵀ A Q, b = Qᵀ d, C ← C Q               (Householder Hessenberg)
//   A X + X Aᵀ + d dᵀ = 0 (balanced A)          (symmetric Kronecker form,
//                                                 N(N+1)/2 unknowns, Gaussian
//                                                 elimination with partial pivoting)
//   rms_i = √(ms_scale_i · C_i X C_iᵀ)
// then per quadrature node f (Hz), ω̃ = omega_scale·f:
//   (jω̃ I − H) y = b                             (Hessenberg elimination, O(n²))
//   PSD_i = psd_scale_i |Σ_j C_ij y_j|²
//   band_bi += w PSD_i,  wk_i += w |W(f)|² PSD_i, peak tracking
// and a golden-section refinement of each accel output's two largest local
// maxima among the nodes (the second where it is at least half the first;
// and the range ends where a bracket reaches them). Sentinels:
// rms_0 = −1 (output rows not finite or the Lyapunov solve failed: no ride),
// iso/wk = −1 (the quadrature reached its limits: those columns absent).

//#include parametric_system.wgsl

const MAX_BAND_ACC: u32 = 256u;
const NL: u32 = N * (N + 1u) / 2u;   // unknowns of the symmetric Lyapunov equation
const MAX_POLES: u32 = N + 8u;       // eigenvalue poles + weighting poles
const MAX_STACK: u32 = 64u;
const MAX_DEPTH: u32 = 60u;          // ride::MAX_DEPTH
const MAX_INTERVALS: u32 = 4096u;    // ride::MAX_INTERVALS
const GOLDEN: REAL = REAL(0.6180339887498949);
const NA2: u32 = 2u * NA;            // two peak candidates per accel output

var<private> hh: array<array<REAL, N>, N>;
var<private> hb: array<REAL, N>;
var<private> hc: array<array<REAL, N>, M>;

// |C_r (jw I − H)⁻¹ b|² for every output r (Hessenberg elimination, pivoting
// between rows k and k+1, then back substitution).
fn response(w: REAL) -> array<REAL, M> {
    // Current pivot row (cr + j ci) and its right-hand side.
    var cr: array<REAL, N>;
    var ci: array<REAL, N>;
    //#unroll
    for (var j = 0u; j < N; j++) {
        cr[j] = -hh[0][j];
        ci[j] = REAL(0.0);
    }
    ci[0] = w;
    var rhs_r = hb[0];
    var rhs_i = REAL(0.0);
    var ur: array<array<REAL, N>, N>;
    var ui: array<array<REAL, N>, N>;
    var yr: array<REAL, N>;   // right-hand sides of U, then the solution
    var yi: array<REAL, N>;
    var dr: array<REAL, N>;   // 1/U_kk
    var di: array<REAL, N>;
    //#unroll
    for (var k = 0u; k < N; k++) {
      if (k + 1u < N) {
        let k1 = min(k + 1u, N - 1u);
        var nr: array<REAL, N>;
        var ni: array<REAL, N>;
        //#unroll
        for (var j = 0u; j < N; j++) {
            nr[j] = -hh[k1][j];
            ni[j] = REAL(0.0);
        }
        ni[k1] = w;
        var nrhs_r = hb[k1];
        var nrhs_i = REAL(0.0);
        let swap = nr[k] * nr[k] > cr[k] * cr[k] + ci[k] * ci[k];
        if (swap) {
            //#unroll
            for (var j = 0u; j < N; j++) {
                if (j >= k) {
                    let tr = cr[j];
                    let ti = ci[j];
                    cr[j] = nr[j];
                    ci[j] = ni[j];
                    nr[j] = tr;
                    ni[j] = ti;
                }
            }
            let tr = rhs_r;
            let ti = rhs_i;
            rhs_r = nrhs_r;
            rhs_i = nrhs_i;
            nrhs_r = tr;
            nrhs_i = ti;
        }
        // inv = 1/c_k, μ = n_k · inv; row k+1 ← row k+1 − μ row k.
        let den = REAL(1.0) / (cr[k] * cr[k] + ci[k] * ci[k]);
        let inv_r = cr[k] * den;
        let inv_i = -ci[k] * den;
        let mu_r = nr[k] * inv_r - ni[k] * inv_i;
        let mu_i = nr[k] * inv_i + ni[k] * inv_r;
        //#unroll
        for (var j = 0u; j < N; j++) {
            if (j > k) {
                nr[j] = nr[j] - (mu_r * cr[j] - mu_i * ci[j]);
                ni[j] = ni[j] - (mu_r * ci[j] + mu_i * cr[j]);
            }
            if (j >= k) {
                ur[k][j] = cr[j];
                ui[k][j] = ci[j];
            }
        }
        nrhs_r = nrhs_r - (mu_r * rhs_r - mu_i * rhs_i);
        nrhs_i = nrhs_i - (mu_r * rhs_i + mu_i * rhs_r);
        yr[k] = rhs_r;
        yi[k] = rhs_i;
        dr[k] = inv_r;
        di[k] = inv_i;
        //#unroll
        for (var j = 0u; j < N; j++) {
            cr[j] = nr[j];
            ci[j] = ni[j];
        }
        rhs_r = nrhs_r;
        rhs_i = nrhs_i;
      }
    }
    {
        let k = N - 1u;
        ur[k][k] = cr[k];
        ui[k][k] = ci[k];
        let den = REAL(1.0) / (cr[k] * cr[k] + ci[k] * ci[k]);
        dr[k] = cr[k] * den;
        di[k] = -ci[k] * den;
        yr[k] = rhs_r;
        yi[k] = rhs_i;
    }
    // Back substitution, bottom up: y_k = (rhs_k − Σ_{j>k} U_kj y_j) / U_kk.
    //#unroll
    for (var kk = 0u; kk < N; kk++) {
        let k = N - 1u - kk;
        var tr = yr[k];
        var ti = yi[k];
        //#unroll
        for (var j = 0u; j < N; j++) {
            if (j > k) {
                tr = tr - (ur[k][j] * yr[j] - ui[k][j] * yi[j]);
                ti = ti - (ur[k][j] * yi[j] + ui[k][j] * yr[j]);
            }
        }
        yr[k] = tr * dr[k] - ti * di[k];
        yi[k] = tr * di[k] + ti * dr[k];
    }

    var g: array<REAL, M>;
    //#unroll
    for (var r = 0u; r < M; r++) {
        var zr = REAL(0.0);
        var zi = REAL(0.0);
        //#unroll
        for (var j = 0u; j < N; j++) {
            zr = zr + hc[r][j] * yr[j];
            zi = zi + hc[r][j] * yi[j];
        }
        g[r] = zr * zr + zi * zi;
    }
    return g;
}

// PSD of every output at f Hz (units²/Hz).
fn psd_at(f: REAL) -> array<REAL, M> {
    var g = response(data[P.d_consts] * f);
    //#unroll
    for (var r = 0u; r < M; r++) {
        g[r] = g[r] * data[P.d_psd_scale + r];
    }
    return g;
}

// |W(f)|² from the uploaded biquads (coefficients of powers of jf).
fn weighting_sq(f: REAL) -> REAL {
    var g = REAL(1.0);
    for (var q = 0u; q < P.n_wk; q++) {
        let o = P.d_wk + 6u * q;
        let f2 = f * f;
        let nr = data[o] - data[o + 2u] * f2;
        let ni = data[o + 1u] * f;
        let dr = data[o + 3u] - data[o + 5u] * f2;
        let di = data[o + 4u] * f;
        g = g * ((nr * nr + ni * ni) / (dr * dr + di * di));
    }
    return g;
}

// Offer output i's local maximum v at node f, bracket [lo, hi], to its two
// peak slots 2i (the largest) and 2i + 1 (the runner-up).
fn offer_peak(i: u32, v: REAL, f: REAL, lo: REAL, hi: REAL,
              val: ptr<function, array<REAL, NA2>>, at: ptr<function, array<REAL, NA2>>,
              blo: ptr<function, array<REAL, NA2>>, bhi: ptr<function, array<REAL, NA2>>) {
    let c0 = 2u * i;
    let c1 = c0 + 1u;
    if (v > (*val)[c0]) {
        (*val)[c1] = (*val)[c0];
        (*at)[c1] = (*at)[c0];
        (*blo)[c1] = (*blo)[c0];
        (*bhi)[c1] = (*bhi)[c0];
        (*val)[c0] = v;
        (*at)[c0] = f;
        (*blo)[c0] = lo;
        (*bhi)[c0] = hi;
    } else if (v > (*val)[c1]) {
        (*val)[c1] = v;
        (*at)[c1] = f;
        (*blo)[c1] = lo;
        (*bhi)[c1] = hi;
    }
}

fn sym_index(i: u32, j: u32) -> u32 {
    let a = min(i, j);
    let b = max(i, j);
    return a * N - (a * (a + 1u)) / 2u + b;
}

// Solve A X + X Aᵀ + d dᵀ = 0 for the balanced system (X symmetric, unknowns x_ij, i ≤ j) and return
// C_r X C_rᵀ per output; ok = false if a pivot vanished or a value is not finite.
struct Lyap {
    q: array<REAL, M>,
    ok: bool,
}

fn lyapunov_outputs(ws: u32) -> Lyap {
    // The NL × NL matrix and right-hand side live in the point's workspace
    // (storage memory): a private array of that size is slow on some drivers.
    let nl = P.n_lyap;   // = NL, but a run-time count: keeps these loops loops
    let lm0 = ws + 2u * N;
    let x0 = lm0 + nl * nl;
    // Balanced (not Hessenberg) A, d, C, stored by main: an orthogonal
    // change of basis mixes the scales a graded system keeps apart, and the
    // elimination loses accuracy on it (1e-8 instead of 1e-12 on the passive
    // vehicle's slow modes).
    let a0 = x0 + nl;
    let b0 = a0 + N * N;
    let c0 = b0 + N;
    for (var k = 0u; k < nl * nl + nl; k++) {
        records[lm0 + k] = REAL(0.0);
    }
    for (var i = 0u; i < N; i++) {
        for (var j = i; j < N; j++) {
            let r = sym_index(i, j);
            for (var k = 0u; k < N; k++) {
                let c1 = r * nl + sym_index(k, j);
                records[lm0 + c1] = records[lm0 + c1] + records[a0 + i * N + k];
                let c2 = r * nl + sym_index(i, k);
                records[lm0 + c2] = records[lm0 + c2] + records[a0 + j * N + k];
            }
            records[x0 + r] = -records[b0 + i] * records[b0 + j];
        }
    }
    var res: Lyap;
    res.ok = true;
    for (var col = 0u; col < nl; col++) {
        var piv = col;
        var best = abs(records[lm0 + col * nl + col]);
        for (var r = col + 1u; r < nl; r++) {
            let v = abs(records[lm0 + r * nl + col]);
            if (v > best) {
                best = v;
                piv = r;
            }
        }
        if (!(best > REAL(0.0))) {
            res.ok = false;
            return res;
        }
        if (piv != col) {
            for (var j = col; j < nl; j++) {
                let t = records[lm0 + col * nl + j];
                records[lm0 + col * nl + j] = records[lm0 + piv * nl + j];
                records[lm0 + piv * nl + j] = t;
            }
            let t = records[x0 + col];
            records[x0 + col] = records[x0 + piv];
            records[x0 + piv] = t;
        }
        let inv = REAL(1.0) / records[lm0 + col * nl + col];
        for (var r = col + 1u; r < nl; r++) {
            let fct = records[lm0 + r * nl + col] * inv;
            if (fct != REAL(0.0)) {
                for (var j = col + 1u; j < nl; j++) {
                    records[lm0 + r * nl + j] = records[lm0 + r * nl + j] - fct * records[lm0 + col * nl + j];
                }
                records[x0 + r] = records[x0 + r] - fct * records[x0 + col];
            }
        }
    }
    for (var kk = 0u; kk < nl; kk++) {
        let k = nl - 1u - kk;
        var t = records[x0 + k];
        for (var j = k + 1u; j < nl; j++) {
            t = t - records[lm0 + k * nl + j] * records[x0 + j];
        }
        records[x0 + k] = t / records[lm0 + k * nl + k];
    }
    for (var r = 0u; r < M; r++) {
        var q = REAL(0.0);
        for (var i = 0u; i < N; i++) {
            for (var j = 0u; j < N; j++) {
                q = q + records[c0 + r * N + i] * records[x0 + sym_index(i, j)] * records[c0 + r * N + j];
            }
        }
        res.q[r] = q;
        res.ok = res.ok && is_finite_real(q);
    }
    return res;
}

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local = local_index(gid);
    if (local >= P.count) {
        return;
    }
    let rec = local * P.stride;
    if (records[rec + 2u] == REAL(0.0)) {
        return;
    }
    var delta: array<REAL, MAX_DELTAS>;
    point_deltas(local, &delta);
    var s: array<REAL, MAX_ENTRIES>;
    form_system(&delta, &s, (N + M + 1u) * N);

    var h: array<array<REAL, N>, N>;
    var c: array<array<REAL, N>, M>;
    var b: array<REAL, N>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            h[i][j] = s[i * N + j];
        }
        b[i] = s[(N + M) * N + i];
    }
    var c_finite = true;
    //#unroll
    for (var r = 0u; r < M; r++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            c[r][j] = s[N * N + r * N + j];
            c_finite = c_finite && is_finite_real(c[r][j]);
        }
    }
    if (!c_finite) {
        records[rec + P.rms_off] = -REAL(1.0);
        return;
    }
    let dsc = balance(&h);
    //#unroll
    for (var j = 0u; j < N; j++) {
        b[j] = b[j] / dsc[j];
        //#unroll
        for (var r = 0u; r < M; r++) {
            c[r][j] = c[r][j] * dsc[j];
        }
    }
    // The balanced system, for the Lyapunov equation (see lyapunov_outputs),
    // normalised: A/α, d/β, C_r/γ_r (max-entry scales), so that no product
    // of a badly scaled system leaves the range; X = (β²/α) X', and
    // C_r X C_rᵀ = (γ_r² β²/α) C_r' X' C_r'ᵀ.
    let ws = workspace(local);
    let a0 = ws + 2u * N + P.n_lyap * P.n_lyap + P.n_lyap;
    var sa = REAL(0.0);
    var sb = REAL(0.0);
    var sc: array<REAL, M>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            sa = max(sa, abs(h[i][j]));
        }
        sb = max(sb, abs(b[i]));
        //#unroll
        for (var r = 0u; r < M; r++) {
            sc[r] = max(sc[r], abs(c[r][i]));
        }
    }
    sa = select(sa, REAL(1.0), sa == REAL(0.0));
    sb = select(sb, REAL(1.0), sb == REAL(0.0));
    //#unroll
    for (var r = 0u; r < M; r++) {
        sc[r] = select(sc[r], REAL(1.0), sc[r] == REAL(0.0));
    }
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            records[a0 + i * N + j] = h[i][j] / sa;
        }
        records[a0 + N * N + i] = b[i] / sb;
        //#unroll
        for (var r = 0u; r < M; r++) {
            records[a0 + N * N + N + r * N + i] = c[r][i] / sc[r];
        }
    }
    hessenberg(&h, &b, &c, true);
    hh = h;
    hb = b;
    hc = c;

    // ---- totals: the Lyapunov equation ----
    var ly = lyapunov_outputs(workspace(local));
    if (!ly.ok) {
        records[rec + P.rms_off] = -REAL(1.0);
        return;
    }
    //#unroll
    for (var r = 0u; r < M; r++) {
        records[rec + P.rms_off + r] =
            sqrt(data[P.d_ms_scale + r] * max(ly.q[r], REAL(0.0))) * (sc[r] * sb / sqrt(sa));
    }
    if ((P.flags & 2u) == 0u) {
        return;
    }

    // ---- poles in the f-plane: eigenvalues, then the weighting's ----
    let omega_scale = data[P.d_consts];
    var pre: array<REAL, MAX_POLES>;
    var pim: array<REAL, MAX_POLES>;
    var np = 0u;
    for (var k = 0u; k < N; k++) {
        let er = records[workspace(local) + 2u * k];
        let ei = records[workspace(local) + 2u * k + 1u];
        if (ei >= REAL(0.0)) {
            pre[np] = abs(ei) / omega_scale;
            pim[np] = abs(er) / omega_scale;
            np = np + 1u;
        }
    }
    for (var k = 0u; k < P.n_extra_poles; k++) {
        if (np < MAX_POLES) {
            pre[np] = data[P.d_extra_poles + 2u * k];
            pim[np] = data[P.d_extra_poles + 2u * k + 1u];
            np = np + 1u;
        }
    }

    // ---- pole-placed quadrature over the segments ----
    var band: array<REAL, MAX_BAND_ACC>;
    var wk: array<REAL, NA>;
    // The two largest local maxima of the peak nodes per output (slot 0 the
    // largest): value, node, bracket [previous node, next node]; and the
    // last node seen (value, f, the node before it, whether it rose).
    var pk_val: array<REAL, NA2>;
    var pk_f: array<REAL, NA2>;
    var pk_lo: array<REAL, NA2>;
    var pk_hi: array<REAL, NA2>;
    var last_g: array<REAL, NA>;
    var last_rising: array<bool, NA>;
    let peak_lo = data[P.d_consts + 1u];
    let peak_hi = data[P.d_consts + 2u];
    for (var i = 0u; i < NA2; i++) {
        pk_val[i] = -REAL(1.0);
        pk_f[i] = peak_lo;
        pk_lo[i] = peak_lo;
        pk_hi[i] = peak_lo;
    }
    //#unroll
    for (var i = 0u; i < NA; i++) {
        last_g[i] = -REAL(1.0);
        last_rising[i] = false;
    }
    var prev_peak = peak_lo;
    var prev_prev_peak = peak_lo;
    var exact = true;
    var intervals = 0u;
    var st_u: array<REAL, MAX_STACK>;
    var st_v: array<REAL, MAX_STACK>;
    var st_d: array<u32, MAX_STACK>;
    let last_tier = P.n_tiers - 1u;
    for (var si = 0u; si < P.n_seg; si++) {
        let code = index[P.i_seg + si];
        let band_of = code & 0xFFFFu;
        let in_w = (code & 0x10000u) != 0u;
        let in_p = (code & 0x20000u) != 0u;
        var sp = 1u;
        st_u[0] = data[P.d_seg + 2u * si];
        st_v[0] = data[P.d_seg + 2u * si + 1u];
        st_d[0] = 0u;
        loop {
            if (sp == 0u) {
                break;
            }
            sp = sp - 1u;
            let u = st_u[sp];
            let v = st_v[sp];
            let depth = st_d[sp];
            let cen = REAL(0.5) * (u + v);
            let hw = REAL(0.5) * (v - u);
            let inv_h = REAL(1.0) / hw;
            var alpha = HUGE;
            var split_at = cen;
            for (var k = 0u; k < np; k++) {
                let y = pim[k] * inv_h;
                let y2 = y * y;
                for (var sgn = 0u; sgn < 2u; sgn++) {
                    var pr = pre[k];
                    if (sgn == 1u) {
                        pr = -pr;
                    }
                    let x = (pr - cen) * inv_h;
                    let a = REAL(0.5) * (sqrt((x - REAL(1.0)) * (x - REAL(1.0)) + y2)
                        + sqrt((x + REAL(1.0)) * (x + REAL(1.0)) + y2));
                    if (a < alpha) {
                        alpha = a;
                        split_at = pr;
                    }
                }
            }
            var tier = P.n_tiers;
            for (var t = 0u; t < P.n_tiers; t++) {
                if (tier == P.n_tiers && alpha >= data[P.d_tier_alpha + t]) {
                    tier = t;
                }
            }
            let give_up = depth >= MAX_DEPTH || intervals >= MAX_INTERVALS || sp + 2u > MAX_STACK;
            if (tier == P.n_tiers) {
                if (!give_up) {
                    let wdt = v - u;
                    var mid = u + REAL(0.5) * wdt;
                    if (split_at > u + REAL(0.05) * wdt && split_at < v - REAL(0.05) * wdt) {
                        mid = split_at;
                    }
                    st_u[sp] = mid;
                    st_v[sp] = v;
                    st_d[sp] = depth + 1u;
                    st_u[sp + 1u] = u;
                    st_v[sp + 1u] = mid;
                    st_d[sp + 1u] = depth + 1u;
                    sp = sp + 2u;
                    continue;
                }
                exact = false;
                tier = last_tier;
            }
            if (intervals >= MAX_INTERVALS) {
                exact = false;
                continue;
            }
            intervals = intervals + 1u;
            let nn = index[P.i_tiers + 2u * tier];
            let off = index[P.i_tiers + 2u * tier + 1u];
            for (var k = 0u; k < nn; k++) {
                let f = cen + hw * data[off + k];
                let wt = hw * data[off + nn + k];
                var g = psd_at(f);
                if (band_of != 0xFFFFu) {
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        let slot = band_of * NA + i;
                        band[slot] = band[slot] + wt * g[min(i, M - 1u)];
                    }
                }
                if (in_w) {
                    let ww = wt * weighting_sq(f);
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        wk[i] = wk[i] + ww * g[min(i, M - 1u)];
                    }
                }
                if (in_p) {
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        let gi = g[min(i, M - 1u)];
                        if (last_rising[i] && gi <= last_g[i]) {
                            offer_peak(i, last_g[i], prev_peak, prev_prev_peak, f,
                                &pk_val, &pk_f, &pk_lo, &pk_hi);
                        }
                        last_rising[i] = gi > last_g[i];
                        last_g[i] = gi;
                    }
                    prev_prev_peak = prev_peak;
                    prev_peak = f;
                }
            }
        }
    }

    // ---- peaks: golden-section refinement inside the bracket of each of the
    // two largest local maxima (the second only if at least half the first),
    // then the range ends a bracket reaches ----
    for (var i = 0u; i < min(P.n_accel, NA); i++) {
        if (last_rising[i]) {
            offer_peak(i, last_g[i], prev_peak, prev_prev_peak, peak_hi,
                &pk_val, &pk_f, &pk_lo, &pk_hi);
        }
        var best_f = pk_f[2u * i];
        var best_g = pk_val[2u * i];
        for (var cand = 0u; cand < 2u; cand++) {
            let c = 2u * i + cand;
            if (cand == 1u && !(pk_val[c] > REAL(0.0) && pk_val[c] >= REAL(0.5) * pk_val[2u * i])) {
                continue;
            }
            var a = pk_lo[c];
            var bb = pk_hi[c];
            var x1 = bb - GOLDEN * (bb - a);
            var x2 = a + GOLDEN * (bb - a);
            var g1 = REAL(0.0);
            var g2 = REAL(0.0);
            var g_lo = REAL(0.0);
            var g_hi = REAL(0.0);
            let at_lo = pk_lo[c] == peak_lo;
            let at_hi = pk_hi[c] == peak_hi;
            // One evaluation per step (one call site keeps the kernel small):
            // steps 0 and 1 evaluate x1 and x2, then each golden step moves one
            // end; the last two steps evaluate the range ends if reached.
            for (var it = 0u; it < P.peak_iters + 4u; it++) {
                var x = x1;
                var slot = 0u;   // 0: g1, 1: g2, 2: g_lo, 3: g_hi
                if (it == 1u) {
                    x = x2;
                    slot = 1u;
                } else if (it >= 2u && it < P.peak_iters + 2u) {
                    if (g1 >= g2) {
                        bb = x2;
                        x2 = x1;
                        g2 = g1;
                        x1 = bb - GOLDEN * (bb - a);
                        x = x1;
                    } else {
                        a = x1;
                        x1 = x2;
                        g1 = g2;
                        x2 = a + GOLDEN * (bb - a);
                        x = x2;
                        slot = 1u;
                    }
                } else if (it == P.peak_iters + 2u) {
                    if (!at_lo) {
                        continue;
                    }
                    x = peak_lo;
                    slot = 2u;
                } else if (it == P.peak_iters + 3u) {
                    if (!at_hi) {
                        continue;
                    }
                    x = peak_hi;
                    slot = 3u;
                }
                var ga = psd_at(x);
                let gx = ga[min(i, M - 1u)];
                if (slot == 0u) {
                    g1 = gx;
                } else if (slot == 1u) {
                    g2 = gx;
                } else if (slot == 2u) {
                    g_lo = gx;
                } else {
                    g_hi = gx;
                }
            }
            var fbest = x2;
            var gbest = g2;
            if (g1 >= g2) {
                fbest = x1;
                gbest = g1;
            }
            if (at_lo && g_lo > gbest) {
                fbest = peak_lo;
                gbest = g_lo;
            }
            if (at_hi && g_hi > gbest) {
                fbest = peak_hi;
                gbest = g_hi;
            }
            if (gbest > best_g) {
                best_f = fbest;
                best_g = gbest;
            }
        }
        records[rec + P.peak_off + i] = best_g;
        records[rec + P.peak_freq_off + i] = best_f;
    }
    if ((P.flags & 4u) != 0u) {
        for (var i = 0u; i < NA; i++) {
            var margin = REAL(0.0);
            for (var jb = 0u; jb < P.n_judged; jb++) {
                let v = sqrt(band[jb * NA + i]) / data[P.d_limit + jb];
                margin = max(margin, v);
            }
            records[rec + P.iso_off + i] = select(-REAL(1.0), margin, exact);
        }
    }
    if ((P.flags & 16u) != 0u) {
        let unit = data[P.d_consts + 3u];
        for (var i = 0u; i < NA; i++) {
            records[rec + P.wk_off + i] = select(-REAL(1.0), unit * sqrt(wk[i]), exact);
        }
    }
}
