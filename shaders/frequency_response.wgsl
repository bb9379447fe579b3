// frequency_response.wgsl — ride metrics of one sweep point per invocation
// (runs after closed_loop_eigen.wgsl in the same submission and skips points
// that kernel found not stable; it reads the eigenvalues that kernel left in
// the record's scratch columns).
//
// CPU twin: src/eval/cpu.rs, src/eval/ride.rs
//
// Why it exists: the ride columns are integrals of the point's PSD, whose
// resonances can be as narrow as 2ζω with ζ = 1e-5. Totals come from the
// Lyapunov equation (exact); band mean squares and the W_k-weighted rms from
// the closed form of the PSD's partial fractions (modal_form.wgsl) where its
// guard holds, else from the pole-placed Gauss–Legendre rule of
// src/eval/ride.rs (its doc states the rule and the bound), with the tables
// uploaded by the host. Its CPU twin is src/eval/cpu.rs (nalgebra Schur,
// bartels_stewart.rs, modal.rs, the same quadrature), compared in
// tests/gpu_vs_cpu.rs, tests/ride_exact.rs and tests/pathological.rs.
//
// Per point:
//   A ← D⁻¹ A D, d ← D⁻¹ d, C ← C D              (balancing)
//   H = Qᵀ A Q, b = Qᵀ d, C ← C Q               (Householder Hessenberg)
//   T = Zᵀ H Z, b ← Zᵀ b, C ← C Z               (Francis QR, francis_qr.wgsl)
//   T X + X Tᵀ + b bᵀ = 0                       (Bartels–Stewart on the complex
//                                                 triangular form of T; where the
//                                                 QR did not converge or that solve
//                                                 fails: the symmetric Kronecker
//                                                 form on the balanced A, N(N+1)/2
//                                                 unknowns, partial pivoting)
//   rms_i = √(ms_scale_i · C_i X C_iᵀ)
// then, for the accel outputs, the partial fractions on T (used where their
// totals reproduce C_i X C_iᵀ): each judged band and W_k in closed form where
// its guard holds; the others by the quadrature, per node f (Hz), ω̃ = omega_scale·f:
//   (jω̃ I − H) y = b                             (Hessenberg elimination, O(n²))
//   PSD_i = psd_scale_i |Σ_j C_ij y_j|²
//   band_bi += w PSD_i,  wk_i += w |W(f)|² PSD_i
// The peak: with partial fractions, nodes of the peak-search tier over the
// peak range and Newton's method on G′ inside the brackets of each accel
// output's two largest local maxima (the second where it is at least half
// the first), values by elimination; without, the quadrature's nodes over
// every segment and golden section in those brackets. The range ends are
// evaluated where a bracket reaches them. Sentinels:
// rms_0 = −1 (output rows not finite or the Lyapunov solve failed: no ride),
// iso/wk = −1 (the quadrature reached its limits: those columns absent).

//#include parametric_system.wgsl
//#include francis_qr.wgsl
//#include modal_form.wgsl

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
// peak slots 2i (the largest) and 2i + 1 (the runner-up) of pk_*.
fn offer_peak(i: u32, v: REAL, f: REAL, lo: REAL, hi: REAL) {
    let c0 = 2u * i;
    let c1 = c0 + 1u;
    if (v > pk_val[c0]) {
        pk_val[c1] = pk_val[c0];
        pk_f[c1] = pk_f[c0];
        pk_lo[c1] = pk_lo[c0];
        pk_hi[c1] = pk_hi[c0];
        pk_val[c0] = v;
        pk_f[c0] = f;
        pk_lo[c0] = lo;
        pk_hi[c0] = hi;
    } else if (v > pk_val[c1]) {
        pk_val[c1] = v;
        pk_f[c1] = f;
        pk_lo[c1] = lo;
        pk_hi[c1] = hi;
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
    // C_r X C_rᵀ = q_r·unit_r² (q is formed from a normalised system).
    unit: array<REAL, M>,
    ok: bool,
}

// C_r X C_rᵀ for T X + X Tᵀ + b bᵀ = 0 on the real Schur form (`t` scaled
// to max |t_ij| = 1 by `tmax`), by Bartels–Stewart on the complex triangular
// form. Each 2 × 2 diagonal block is triangularised by the unitary
// Q = [u, u⊥] (u a unit eigenvector of the block), applied to T's rows and
// columns, to b and to C; then, bottom up,
//   x_ij = −(b_i b̄_j + Σ_{k>i} t_ik x_kj + Σ_{k>j} x_ik t̄_jk)/(t_ii + t̄_jj),
// X Hermitian (x_ii real). No pivot: t_ii + t̄_jj = λ_i + λ̄_j ≠ 0 for a
// stable T. b and the rows of C are normalised by their max entries.
fn schur_lyapunov(t: ptr<function, array<array<REAL, N>, N>>, b: ptr<function, array<REAL, N>>,
                  c: ptr<function, array<array<REAL, N>, M>>, tmax: REAL) -> Lyap {
    var res: Lyap;
    var ct: array<array<CPLX, N>, N>;
    var cb: array<CPLX, N>;
    var cm: array<array<CPLX, N>, M>;
    var bmax = REAL(0.0);
    //#unroll
    for (var i = 0u; i < N; i++) {
        bmax = max(bmax, abs((*b)[i]));
    }
    bmax = select(bmax, REAL(1.0), bmax == REAL(0.0));
    var cmax: array<REAL, M>;
    //#unroll
    for (var r = 0u; r < M; r++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            cmax[r] = max(cmax[r], abs((*c)[r][j]));
        }
        cmax[r] = select(cmax[r], REAL(1.0), cmax[r] == REAL(0.0));
        res.unit[r] = cmax[r] * bmax / sqrt(tmax);
    }
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            ct[i][j] = CPLX((*t)[i][j], REAL(0.0));
        }
        cb[i] = CPLX((*b)[i] / bmax, REAL(0.0));
        //#unroll
        for (var r = 0u; r < M; r++) {
            cm[r][i] = CPLX((*c)[r][i] / cmax[r], REAL(0.0));
        }
    }
    //#unroll
    for (var p = 0u; p < N; p++) {
      if (p + 1u < N) {
        let q = min(p + 1u, N - 1u);
        if (ct[q][p].x != REAL(0.0)) {
            let a = ct[p][p].x;
            let bb = ct[p][q].x;
            let cc = ct[q][p].x;
            let d = ct[q][q].x;
            let half = REAL(0.5) * (a - d);
            let disc = half * half + bb * cc;
            var lam = CPLX(REAL(0.5) * (a + d), sqrt(abs(disc)));
            if (disc >= REAL(0.0)) {
                lam = CPLX(lam.x + lam.y, REAL(0.0));
            }
            let u = block_eigenvector(a, bb, cc, d, lam);
            let nu = sqrt(cabs2(u[0]) + cabs2(u[1]));
            let u0 = u[0] / nu;
            let u1 = u[1] / nu;
            // Rows p, q ← Qᴴ [rows p; q]; columns p, q ← [columns p, q] Q.
            //#unroll
            for (var j = 0u; j < N; j++) {
                let rp = ct[p][j];
                let rq = ct[q][j];
                ct[p][j] = cmul(cconj(u0), rp) + cmul(cconj(u1), rq);
                ct[q][j] = cmul(u0, rq) - cmul(u1, rp);
            }
            let bp = cb[p];
            let bq = cb[q];
            cb[p] = cmul(cconj(u0), bp) + cmul(cconj(u1), bq);
            cb[q] = cmul(u0, bq) - cmul(u1, bp);
            //#unroll
            for (var i = 0u; i < N; i++) {
                let cp = ct[i][p];
                let cq = ct[i][q];
                ct[i][p] = cmul(cp, u0) + cmul(cq, u1);
                ct[i][q] = cmul(cq, cconj(u0)) - cmul(cp, cconj(u1));
            }
            //#unroll
            for (var r = 0u; r < M; r++) {
                let cp = cm[r][p];
                let cq = cm[r][q];
                cm[r][p] = cmul(cp, u0) + cmul(cq, u1);
                cm[r][q] = cmul(cq, cconj(u0)) - cmul(cp, cconj(u1));
            }
            ct[q][p] = CPLX(REAL(0.0), REAL(0.0));
        }
      }
    }
    var x: array<array<CPLX, N>, N>;
    //#unroll
    for (var ii = 0u; ii < N; ii++) {
        let i = N - 1u - ii;
        //#unroll
        for (var jj = 0u; jj < N; jj++) {
            let j = N - 1u - jj;
            if (j <= i) {
                var r = -cmul(cb[i], cconj(cb[j]));
                //#unroll
                for (var k = 0u; k < N; k++) {
                    if (k > i) {
                        r = r - cmul(ct[i][k], x[k][j]);
                    }
                    if (k > j) {
                        r = r - cmul(x[i][k], cconj(ct[j][k]));
                    }
                }
                var v = cdiv(r, ct[i][i] + cconj(ct[j][j]));
                if (i == j) {
                    v.y = REAL(0.0);
                }
                x[i][j] = v;
                x[j][i] = cconj(v);
            }
        }
    }
    res.ok = true;
    //#unroll
    for (var r = 0u; r < M; r++) {
        var q = REAL(0.0);
        //#unroll
        for (var i = 0u; i < N; i++) {
            var xc = CPLX(REAL(0.0), REAL(0.0));
            //#unroll
            for (var j = 0u; j < N; j++) {
                xc = xc + cmul(x[i][j], cconj(cm[r][j]));
            }
            q = q + (cm[r][i].x * xc.x - cm[r][i].y * xc.y);
        }
        res.q[r] = q;
        res.ok = res.ok && is_finite_real(q) && q >= REAL(0.0);
    }
    return res;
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

// The balanced system's max-entry scales: A/α, d/β, C_r/γ_r (see
// balance_and_store).
struct Scales {
    sa: REAL,
    sb: REAL,
    sc: array<REAL, M>,
}

// The real Schur form's state: T was iterated on H/tmax; ok = converged.
struct Schur {
    tmax: REAL,
    ok: bool,
}

// What the closed form delivered: whether the partial fractions are used
// at all (`modal`), and whether W_k came from them.
struct ClosedForm {
    modal: bool,
    wk_exact: bool,
}

// A refined peak candidate: frequency, PSD value, whether it was found.
struct Peak {
    f: REAL,
    g: REAL,
    found: bool,
}

// Form S(p) at the point and split it into A (h), d (b) and C (c); false
// if a row of C is not finite.
fn load_point(local: u32, h: ptr<function, array<array<REAL, N>, N>>, b: ptr<function, array<REAL, N>>,
              c: ptr<function, array<array<REAL, N>, M>>) -> bool {
    var delta: array<REAL, MAX_DELTAS>;
    point_deltas(local, &delta);
    var s: array<REAL, MAX_ENTRIES>;
    form_system(&delta, &s, (N + M + 1u) * N);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            (*h)[i][j] = s[i * N + j];
        }
        (*b)[i] = s[(N + M) * N + i];
    }
    var c_finite = true;
    //#unroll
    for (var r = 0u; r < M; r++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            (*c)[r][j] = s[N * N + r * N + j];
            c_finite = c_finite && is_finite_real((*c)[r][j]);
        }
    }
    return c_finite;
}

// Balance A, d, C and store the balanced system in the point's workspace
// for the Lyapunov equation (see lyapunov_outputs), normalised: A/α, d/β,
// C_r/γ_r (max-entry scales), so that no product of a badly scaled system
// leaves the range; X = (β²/α) X', and C_r X C_rᵀ = (γ_r² β²/α) C_r' X' C_r'ᵀ.
fn balance_and_store(local: u32, h: ptr<function, array<array<REAL, N>, N>>, b: ptr<function, array<REAL, N>>,
                     c: ptr<function, array<array<REAL, N>, M>>) -> Scales {
    let dsc = balance(h);
    //#unroll
    for (var j = 0u; j < N; j++) {
        (*b)[j] = (*b)[j] / dsc[j];
        //#unroll
        for (var r = 0u; r < M; r++) {
            (*c)[r][j] = (*c)[r][j] * dsc[j];
        }
    }
    let ws = workspace(local);
    let a0 = ws + 2u * N + P.n_lyap * P.n_lyap + P.n_lyap;
    var sa = REAL(0.0);
    var sb = REAL(0.0);
    var sc: array<REAL, M>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            sa = max(sa, abs((*h)[i][j]));
        }
        sb = max(sb, abs((*b)[i]));
        //#unroll
        for (var r = 0u; r < M; r++) {
            sc[r] = max(sc[r], abs((*c)[r][i]));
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
            records[a0 + i * N + j] = (*h)[i][j] / sa;
        }
        records[a0 + N * N + i] = (*b)[i] / sb;
        //#unroll
        for (var r = 0u; r < M; r++) {
            records[a0 + N * N + N + r * N + i] = (*c)[r][i] / sc[r];
        }
    }
    return Scales(sa, sb, sc);
}

// The real Schur form T = Zᵀ H Z, Zᵀ b, C Z (francis_qr.wgsl) in place of
// tq, zb, zc, iterated on H/max|h|; mt = T.
fn real_schur(tq: ptr<function, array<array<REAL, N>, N>>, zb: ptr<function, array<REAL, N>>,
              zc: ptr<function, array<array<REAL, N>, M>>) -> Schur {
    var tmax = REAL(0.0);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            tmax = max(tmax, abs((*tq)[i][j]));
        }
    }
    var schur = tmax > REAL(0.0) && is_finite_real(tmax);
    let inv_t = select(REAL(1.0), REAL(1.0) / tmax, schur);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            (*tq)[i][j] = (*tq)[i][j] * inv_t;
        }
    }
    schur = francis_qr(tq, zb, zc, true, schur);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            mt[i][j] = (*tq)[i][j] * tmax;
        }
    }
    return Schur(tmax, schur);
}

// Totals: the Lyapunov equation, by Bartels–Stewart on T; where the
// iteration did not converge or that solve fails, in Kronecker form on the
// balanced A (and *schur becomes false).
fn ride_totals(local: u32, schur: ptr<function, bool>, tq: ptr<function, array<array<REAL, N>, N>>,
               zb: ptr<function, array<REAL, N>>, zc: ptr<function, array<array<REAL, N>, M>>,
               tmax: REAL, scales: Scales) -> Lyap {
    var ly: Lyap;
    ly.ok = false;
    if (*schur) {
        ly = schur_lyapunov(tq, zb, zc, tmax);
    }
    if (!ly.ok) {
        *schur = false;
        ly = lyapunov_outputs(workspace(local));
        //#unroll
        for (var r = 0u; r < M; r++) {
            ly.unit[r] = scales.sc[r] * scales.sb / sqrt(scales.sa);
        }
    }
    return ly;
}

// Closed form (modal_form.wgsl): the partial fractions of the accel outputs
// on T, taken (`modal`) where they reproduce the Lyapunov totals; then each
// judged band and W_k where its guard holds (for every accel output), the
// others left to the quadrature.
fn closed_form(zb: ptr<function, array<REAL, N>>, zc: ptr<function, array<array<REAL, N>, M>>,
               ly: Lyap, schur: bool, omega_scale: REAL,
               band: ptr<function, array<REAL, MAX_BAND_ACC>>,
               band_exact: ptr<function, array<bool, MAX_BAND_ACC>>,
               wk: ptr<function, array<REAL, NA>>) -> ClosedForm {
    var wk_exact = false;
    var modal = schur;
    modal = modal && modal_form(zb, zc);
    for (var i = 0u; i < min(P.n_accel, NA); i++) {
        let lyap = ly.q[i] * ly.unit[i] * ly.unit[i];
        let tot = modal_total(i);
        modal = modal && is_finite_real(tot) && abs(tot - lyap) <= modal_agreement() * abs(lyap);
    }
    var vals: array<REAL, NA>;
    if (modal && (P.flags & 4u) != 0u) {
        for (var jb = 0u; jb < P.n_judged; jb++) {
            let w1 = omega_scale * data[P.d_band_edges + 2u * jb];
            let w2 = omega_scale * data[P.d_band_edges + 2u * jb + 1u];
            if (modal_band(w1, w2, &vals)) {
                (*band_exact)[jb] = true;
                for (var i = 0u; i < NA; i++) {
                    (*band)[jb * NA + i] = data[P.d_psd_scale + i] / omega_scale * vals[i];
                }
            }
        }
    }
    if (modal && (P.flags & 48u) == 48u) {
        if (modal_weighted(omega_scale * data[P.d_consts + 4u], omega_scale * data[P.d_consts + 5u], &vals)) {
            wk_exact = true;
            for (var i = 0u; i < NA; i++) {
                (*wk)[i] = data[P.d_psd_scale + i] / omega_scale * vals[i];
            }
        }
    }
    return ClosedForm(modal, wk_exact);
}

// Poles in the f-plane: eigenvalues (left in the workspace by the eigen
// kernel), then the weighting's.
var<private> pole_re: array<REAL, MAX_POLES>;
var<private> pole_im: array<REAL, MAX_POLES>;
var<private> n_poles: u32;
var<private> n_poles_vehicle: u32;   // the peak search's: the PSD's own poles

// Fill pole_re, pole_im, n_poles and n_poles_vehicle.
fn pole_images(local: u32, omega_scale: REAL) {
    var np = 0u;
    for (var k = 0u; k < N; k++) {
        let er = records[workspace(local) + 2u * k];
        let ei = records[workspace(local) + 2u * k + 1u];
        if (ei >= REAL(0.0)) {
            pole_re[np] = abs(ei) / omega_scale;
            pole_im[np] = abs(er) / omega_scale;
            np = np + 1u;
        }
    }
    n_poles_vehicle = np;
    for (var k = 0u; k < P.n_extra_poles; k++) {
        if (np < MAX_POLES) {
            pole_re[np] = data[P.d_extra_poles + 2u * k];
            pole_im[np] = data[P.d_extra_poles + 2u * k + 1u];
            np = np + 1u;
        }
    }
    n_poles = np;
}

// The two largest local maxima of the peak nodes per output (slot 0 the
// largest): value, node, bracket [previous node, next node]; and the last
// node seen (value, f, the node before it, whether it rose).
var<private> pk_val: array<REAL, NA2>;
var<private> pk_f: array<REAL, NA2>;
var<private> pk_lo: array<REAL, NA2>;
var<private> pk_hi: array<REAL, NA2>;
var<private> last_g: array<REAL, NA>;
var<private> last_rising: array<bool, NA>;
var<private> prev_peak: REAL;
var<private> prev_prev_peak: REAL;

// Reset the peak nodes' state to "nothing seen" at the range start.
fn init_peak_nodes(peak_lo: REAL) {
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
    prev_peak = peak_lo;
    prev_prev_peak = peak_lo;
}

// Pole-placed quadrature over the segments. Where `modal`: only the
// segments whose band (or W_k) is not exact, then the peak search on one
// more segment, the peak range, with the peak-search tier (uploaded after
// the quadrature's tiers); else every segment, the peak from their nodes.
// Returns whether every band/W_k interval stayed within the limits.
fn quadrature(modal: bool, wk_exact: bool, peak_lo: REAL, peak_hi: REAL,
              band: ptr<function, array<REAL, MAX_BAND_ACC>>,
              band_exact: ptr<function, array<bool, MAX_BAND_ACC>>,
              wk: ptr<function, array<REAL, NA>>) -> bool {
    var exact = true;
    var intervals = 0u;
    var st_u: array<REAL, MAX_STACK>;
    var st_v: array<REAL, MAX_STACK>;
    var st_d: array<u32, MAX_STACK>;
    let n_pass = P.n_seg + select(0u, 1u, modal);
    for (var si = 0u; si < n_pass; si++) {
        let peak_pass = si == P.n_seg;
        var band_of = 0xFFFFu;
        var in_w = false;
        var in_p = true;
        var sp = 1u;
        st_u[0] = peak_lo;
        st_v[0] = peak_hi;
        if (!peak_pass) {
            let code = index[P.i_seg + si];
            band_of = code & 0xFFFFu;
            in_w = (code & 0x10000u) != 0u;
            in_p = (code & 0x20000u) != 0u;
            st_u[0] = data[P.d_seg + 2u * si];
            st_v[0] = data[P.d_seg + 2u * si + 1u];
            if (modal) {
                if (band_of != 0xFFFFu && (*band_exact)[band_of]) {
                    band_of = 0xFFFFu;
                }
                in_w = in_w && !wk_exact;
                in_p = false;
                if (band_of == 0xFFFFu && !in_w) {
                    continue;
                }
            }
        }
        let tier_first = select(0u, P.n_tiers, peak_pass);
        let tier_end = select(P.n_tiers, P.n_tiers + 1u, peak_pass);
        let last_tier = tier_end - 1u;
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
            // ride::min_alpha_sq: α² = (x² + y² + 1 + |z − 1||z + 1|)/2 of
            // the pole image on the centre's side of 0.
            var alpha_sq = HUGE;
            var split_at = cen;
            for (var k = 0u; k < select(n_poles, n_poles_vehicle, peak_pass); k++) {
                let y = pole_im[k] * inv_h;
                let y2 = y * y;
                let pr = select(pole_re[k], -pole_re[k], cen < REAL(0.0));
                let x = (pr - cen) * inv_h;
                let d2 = ((x - REAL(1.0)) * (x - REAL(1.0)) + y2) * ((x + REAL(1.0)) * (x + REAL(1.0)) + y2);
                let a2 = REAL(0.5) * (x * x + y2 + REAL(1.0) + sqrt(d2));
                if (a2 < alpha_sq) {
                    alpha_sq = a2;
                    split_at = pr;
                }
            }
            var tier = tier_end;
            for (var t = tier_first; t < tier_end; t++) {
                if (tier == tier_end && alpha_sq >= data[P.d_tier_alpha_sq + t]) {
                    tier = t;
                }
            }
            let give_up = depth >= MAX_DEPTH || intervals >= MAX_INTERVALS || sp + 2u > MAX_STACK;
            if (tier == tier_end) {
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
                exact = exact && peak_pass;
                tier = last_tier;
            }
            if (intervals >= MAX_INTERVALS) {
                exact = exact && peak_pass;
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
                        (*band)[slot] = (*band)[slot] + wt * g[min(i, M - 1u)];
                    }
                }
                if (in_w) {
                    let ww = wt * weighting_sq(f);
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        (*wk)[i] = (*wk)[i] + ww * g[min(i, M - 1u)];
                    }
                }
                if (in_p) {
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        let gi = g[min(i, M - 1u)];
                        if (last_rising[i] && gi <= last_g[i]) {
                            offer_peak(i, last_g[i], prev_peak, prev_prev_peak, f);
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
    return exact;
}

// Newton on the partial fractions' G′ (ω̃ = omega_scale·f) inside peak
// slot c's bracket, the value by elimination; the node and the range ends
// the bracket reaches are candidates too. found = false: no modal maximum.
fn refine_peak_newton(i: u32, c: u32, omega_scale: REAL, peak_lo: REAL, peak_hi: REAL,
                      at_lo: bool, at_hi: bool) -> Peak {
    let nw = modal_refine_max(i, omega_scale * pk_lo[c], omega_scale * pk_hi[c],
                              omega_scale * pk_f[c]);
    if (nw.y == REAL(0.0)) {
        return Peak(REAL(0.0), REAL(0.0), false);
    }
    var fbest = nw.x / omega_scale;
    var ga = psd_at(fbest);
    var gbest = ga[min(i, M - 1u)];
    if (pk_val[c] > gbest) {
        fbest = pk_f[c];
        gbest = pk_val[c];
    }
    if (at_lo) {
        ga = psd_at(peak_lo);
        if (ga[min(i, M - 1u)] > gbest) {
            fbest = peak_lo;
            gbest = ga[min(i, M - 1u)];
        }
    }
    if (at_hi) {
        ga = psd_at(peak_hi);
        if (ga[min(i, M - 1u)] > gbest) {
            fbest = peak_hi;
            gbest = ga[min(i, M - 1u)];
        }
    }
    return Peak(fbest, gbest, true);
}

// Golden-section search for output i's maximum inside peak slot c's
// bracket, then the range ends the bracket reaches.
fn refine_peak_golden(i: u32, c: u32, peak_lo: REAL, peak_hi: REAL, at_lo: bool, at_hi: bool) -> Peak {
    var a = pk_lo[c];
    var bb = pk_hi[c];
    var x1 = bb - GOLDEN * (bb - a);
    var x2 = a + GOLDEN * (bb - a);
    var g1 = REAL(0.0);
    var g2 = REAL(0.0);
    var g_lo = REAL(0.0);
    var g_hi = REAL(0.0);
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
    return Peak(fbest, gbest, true);
}

// Peaks: refinement inside the bracket of each of the two largest local
// maxima (the second only if at least half the first), then the range ends
// a bracket reaches; writes the peak PSD and frequency columns.
fn write_peaks(rec: u32, modal: bool, omega_scale: REAL, peak_lo: REAL, peak_hi: REAL) {
    for (var i = 0u; i < min(P.n_accel, NA); i++) {
        if (last_rising[i]) {
            offer_peak(i, last_g[i], prev_peak, prev_prev_peak, peak_hi);
        }
        var best_f = pk_f[2u * i];
        var best_g = pk_val[2u * i];
        for (var cand = 0u; cand < 2u; cand++) {
            let c = 2u * i + cand;
            if (cand == 1u && !(pk_val[c] > REAL(0.0) && pk_val[c] >= REAL(0.5) * pk_val[2u * i])) {
                continue;
            }
            let at_lo = pk_lo[c] == peak_lo;
            let at_hi = pk_hi[c] == peak_hi;
            var pk = Peak(REAL(0.0), REAL(0.0), false);
            if (modal) {
                pk = refine_peak_newton(i, c, omega_scale, peak_lo, peak_hi, at_lo, at_hi);
            }
            if (!pk.found) {
                pk = refine_peak_golden(i, c, peak_lo, peak_hi, at_lo, at_hi);
            }
            if (pk.g > best_g) {
                best_f = pk.f;
                best_g = pk.g;
            }
        }
        records[rec + P.peak_off + i] = best_g;
        records[rec + P.peak_freq_off + i] = best_f;
    }
}

// The iso margin (largest band rms over its limit) and weighted-rms
// columns; −1 where the quadrature reached its limits.
fn write_band_metrics(rec: u32, exact: bool, band: ptr<function, array<REAL, MAX_BAND_ACC>>,
                      wk: ptr<function, array<REAL, NA>>) {
    if ((P.flags & 4u) != 0u) {
        for (var i = 0u; i < NA; i++) {
            var margin = REAL(0.0);
            for (var jb = 0u; jb < P.n_judged; jb++) {
                let v = sqrt((*band)[jb * NA + i]) / data[P.d_limit + jb];
                margin = max(margin, v);
            }
            records[rec + P.iso_off + i] = select(-REAL(1.0), margin, exact);
        }
    }
    if ((P.flags & 16u) != 0u) {
        let unit = data[P.d_consts + 3u];
        for (var i = 0u; i < NA; i++) {
            records[rec + P.wk_off + i] = select(-REAL(1.0), unit * sqrt((*wk)[i]), exact);
        }
    }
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
    var h: array<array<REAL, N>, N>;
    var c: array<array<REAL, N>, M>;
    var b: array<REAL, N>;
    if (!load_point(local, &h, &b, &c)) {
        records[rec + P.rms_off] = -REAL(1.0);
        return;
    }
    let scales = balance_and_store(local, &h, &b, &c);
    hessenberg(&h, &b, &c, true);
    hh = h;
    hb = b;
    hc = c;
    var tq = h;
    var zb = b;
    var zc = c;
    let sf = real_schur(&tq, &zb, &zc);
    var schur = sf.ok;
    let ly = ride_totals(local, &schur, &tq, &zb, &zc, sf.tmax, scales);
    if (!ly.ok) {
        records[rec + P.rms_off] = -REAL(1.0);
        return;
    }
    //#unroll
    for (var r = 0u; r < M; r++) {
        records[rec + P.rms_off + r] =
            sqrt(data[P.d_ms_scale + r] * max(ly.q[r], REAL(0.0))) * ly.unit[r];
    }
    if ((P.flags & 2u) == 0u) {
        return;
    }
    let omega_scale = data[P.d_consts];
    var band: array<REAL, MAX_BAND_ACC>;
    var band_exact: array<bool, MAX_BAND_ACC>;
    var wk: array<REAL, NA>;
    let cf = closed_form(&zb, &zc, ly, schur, omega_scale, &band, &band_exact, &wk);
    pole_images(local, omega_scale);
    let peak_lo = data[P.d_consts + 1u];
    let peak_hi = data[P.d_consts + 2u];
    init_peak_nodes(peak_lo);
    let exact = quadrature(cf.modal, cf.wk_exact, peak_lo, peak_hi, &band, &band_exact, &wk);
    write_peaks(rec, cf.modal, omega_scale, peak_lo, peak_hi);
    write_band_metrics(rec, exact, &band, &wk);
}
