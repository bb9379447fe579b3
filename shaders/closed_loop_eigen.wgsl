// closed_loop_eigen.wgsl — eigenvalues and stability of A(p), one invocation per
// sweep point.
//
// CPU twin: src/eval/cpu.rs
//
// Why it exists: the stability map (spectral abscissa, minimum damping, stable /
// converged flags, optionally every eigenvalue) is the core of a sweep and the
// part worth running on a GPU. Its CPU twin is src/eval/cpu.rs (nalgebra's
// Schur), compared in tests/gpu_vs_cpu.rs.
//
// Per point:
//   A ← D⁻¹ A D                         (balancing, parametric_system.wgsl;
//                                        overflow-safe norms, A pre-scaled
//                                        only if max|a_ij| > 1e30)
//   A ← A/α, α = max|a_ij|             (keeps f32 products in range)
//   H = Qᵀ A Q                          (Householder Hessenberg)
//   Francis double-shift QR (francis_qr.wgsl) on the active window [l, hi]
//   with deflation when |h_{k,k−1}| ≤ ε (|h_{k−1,k−1}| + |h_{kk}|), a real
//   pair of shifts collapsed to the one nearer h_{hi,hi} (as dlahqr),
//   LAPACK's exceptional shifts at 10 and 20 iterations without deflation,
//   and a cap on the total iterations;
//   λ from the 1×1 and 2×2 diagonal blocks, times α.
//
// francis_qr.wgsl says how the lane-dependent window is handled with
// constant indices.
//
// Record columns written (REAL): spectral_abscissa, min_damping (2.0 when there is
// no oscillatory eigenvalue: the host turns it into NaN), stable, converged, and
// the sorted eigenvalues if flags bit 0. The host writes NaN into the eigen
// columns of non-converged points.

//#include parametric_system.wgsl
//#include francis_qr.wgsl

// A(p) as loaded: max |a_ij| and whether every entry is finite.
struct Loaded {
    amax: REAL,
    finite: bool,
}

// Form A(p) at the point into h.
fn load_state_matrix(local: u32, h: ptr<function, array<array<REAL, N>, N>>) -> Loaded {
    var delta: array<REAL, MAX_DELTAS>;
    point_deltas(local, &delta);
    var s: array<REAL, MAX_ENTRIES>;
    form_system(&delta, &s, N * N);
    var amax = REAL(0.0);
    var finite = true;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            let v = s[i * N + j];
            (*h)[i][j] = v;
            finite = finite && is_finite_real(v);
            amax = max(amax, abs(v));
        }
    }
    return Loaded(amax, finite);
}

// Balance first (its norms are overflow- and underflow-safe), then scale
// to max |h_ij| = 1: scaling first would flush the 1e-30 entries of a
// badly scaled f32 matrix (1e30 beside 1e-30) to zero. Only a matrix near
// the top of the range is scaled down before balancing (to 1e30). Then the
// Hessenberg reduction; returns α, the scale taken out of h.
fn balance_scale_reduce(h: ptr<function, array<array<REAL, N>, N>>, loaded: Loaded,
                        dummy_b: ptr<function, array<REAL, N>>,
                        dummy_c: ptr<function, array<array<REAL, N>, M>>) -> REAL {
    var alpha = REAL(1.0);
    if (loaded.finite && loaded.amax > REAL(1e30)) {
        alpha = loaded.amax * REAL(1e-30);
        let inv_pre = REAL(1.0) / alpha;
        //#unroll
        for (var i = 0u; i < N; i++) {
            //#unroll
            for (var j = 0u; j < N; j++) {
                (*h)[i][j] = (*h)[i][j] * inv_pre;
            }
        }
    }
    if (loaded.finite) {
        balance(h);
        var bmax = REAL(0.0);
        //#unroll
        for (var i = 0u; i < N; i++) {
            //#unroll
            for (var j = 0u; j < N; j++) {
                bmax = max(bmax, abs((*h)[i][j]));
            }
        }
        if (bmax > REAL(0.0)) {
            alpha = alpha * bmax;
            let inv_b = REAL(1.0) / bmax;
            //#unroll
            for (var i = 0u; i < N; i++) {
                //#unroll
                for (var j = 0u; j < N; j++) {
                    (*h)[i][j] = (*h)[i][j] * inv_b;
                }
            }
        }
        hessenberg(h, dummy_b, dummy_c, false);
    }
    return alpha;
}

// Eigenvalues from the 1×1 and 2×2 diagonal blocks of the quasi-triangular h.
fn block_eigenvalues(h: ptr<function, array<array<REAL, N>, N>>, er: ptr<function, array<REAL, N>>,
                     ei: ptr<function, array<REAL, N>>) {
    var skip = false;
    //#unroll
    for (var k = 0u; k < N; k++) {
        if (skip) {
            skip = false;
        } else if (k + 1u < N && (*h)[min(k + 1u, N - 1u)][k] != REAL(0.0)) {
            let a = (*h)[k][k];
            let b = (*h)[k][min(k + 1u, N - 1u)];
            let c = (*h)[min(k + 1u, N - 1u)][k];
            let d = (*h)[min(k + 1u, N - 1u)][min(k + 1u, N - 1u)];
            let m = REAL(0.5) * (a + d);
            let p = REAL(0.5) * (a - d);
            let disc = p * p + b * c;
            let rt = sqrt(abs(disc));
            if (disc >= REAL(0.0)) {
                (*er)[k] = m + rt;
                (*ei)[k] = REAL(0.0);
                (*er)[min(k + 1u, N - 1u)] = m - rt;
                (*ei)[min(k + 1u, N - 1u)] = REAL(0.0);
            } else {
                (*er)[k] = m;
                (*ei)[k] = rt;
                (*er)[min(k + 1u, N - 1u)] = m;
                (*ei)[min(k + 1u, N - 1u)] = -rt;
            }
            skip = true;
        } else {
            (*er)[k] = (*h)[k][k];
            (*ei)[k] = REAL(0.0);
        }
    }
}

// The minimum damping of the oscillatory eigenvalues (2.0 when there is
// none). Damping and the oscillation threshold are scale invariant: form
// them from λ/(α s), s = max_k max(|Re|, |Im|) of the scaled eigenvalues, so
// that no modulus overflows (|λ| ~ 1e20 in f32) or underflows.
fn min_damping(er: ptr<function, array<REAL, N>>, ei: ptr<function, array<REAL, N>>) -> REAL {
    var sm = REAL(0.0);
    //#unroll
    for (var k = 0u; k < N; k++) {
        sm = max(sm, max(abs((*er)[k]), abs((*ei)[k])));
    }
    var inv_s = REAL(1.0);
    if (sm > REAL(0.0) && is_finite_real(sm)) {
        inv_s = REAL(1.0) / sm;
    }
    var radius = REAL(0.0);
    //#unroll
    for (var k = 0u; k < N; k++) {
        let x = (*er)[k] * inv_s;
        let y = (*ei)[k] * inv_s;
        radius = max(radius, sqrt(x * x + y * y));
    }
    // metrics::OSCILLATORY_REL and REAL_AXIS_SQRT_EPS: a pair within
    // 8·√ε·|λ| of the real axis is a double real pole split by rounding (a
    // variable: naga does not fold sqrt of an f64 constant).
    var eps = EPS;
    let near_real = REAL(8.0) * sqrt(eps);
    var zeta = REAL(2.0);
    //#unroll
    for (var k = 0u; k < N; k++) {
        let x = (*er)[k] * inv_s;
        let y = (*ei)[k] * inv_s;
        let modulus = sqrt(x * x + y * y);
        if (abs(y) > max(REAL(1e-9) * radius, near_real * modulus)) {
            zeta = min(zeta, -x / modulus);
        }
    }
    return zeta;
}

// λ ← α λ; returns the spectral abscissa and clears *ok if an eigenvalue is
// beyond the range (or NaN): that is not a converged answer.
fn unscale_eigenvalues(er: ptr<function, array<REAL, N>>, ei: ptr<function, array<REAL, N>>,
                       alpha: REAL, ok: ptr<function, bool>) -> REAL {
    var abscissa = -REAL(3.0e38);
    //#unroll
    for (var k = 0u; k < N; k++) {
        (*er)[k] = (*er)[k] * alpha;
        (*ei)[k] = (*ei)[k] * alpha;
        abscissa = max(abscissa, (*er)[k]);
        *ok = *ok && is_finite_real((*er)[k]) && is_finite_real((*ei)[k]);
    }
    return abscissa;
}

// The eigenvalues into the ride kernel's scratch (flags bit 3) and, sorted,
// into the record's eigenvalue columns (flags bit 0).
fn write_eigenvalues(local: u32, rec: u32, er: ptr<function, array<REAL, N>>, ei: ptr<function, array<REAL, N>>) {
    if ((P.flags & 8u) != 0u) {
        // For the ride kernel (its quadrature nodes follow the poles).
        let ws = workspace(local);
        //#unroll
        for (var k = 0u; k < N; k++) {
            records[ws + 2u * k] = (*er)[k];
            records[ws + 2u * k + 1u] = (*ei)[k];
        }
    }
    if ((P.flags & 1u) != 0u) {
        // Odd–even transposition sort: descending real, then descending imaginary.
        //#unroll
        for (var sweep = 0u; sweep < N; sweep++) {
            //#unroll
            for (var k = 0u; k < N; k++) {
                if (k + 1u < N && k % 2u == sweep % 2u) {
                    let k1 = min(k + 1u, N - 1u);
                    let swap = (*er)[k] < (*er)[k1] || ((*er)[k] == (*er)[k1] && (*ei)[k] < (*ei)[k1]);
                    if (swap) {
                        let tr_ = (*er)[k];
                        let ti_ = (*ei)[k];
                        (*er)[k] = (*er)[k1];
                        (*ei)[k] = (*ei)[k1];
                        (*er)[k1] = tr_;
                        (*ei)[k1] = ti_;
                    }
                }
            }
        }
        //#unroll
        for (var k = 0u; k < N; k++) {
            records[rec + P.eig_off + 2u * k] = (*er)[k];
            records[rec + P.eig_off + 2u * k + 1u] = (*ei)[k];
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
    var h: array<array<REAL, N>, N>;
    let loaded = load_state_matrix(local, &h);
    var dummy_b: array<REAL, N>;
    var dummy_c: array<array<REAL, N>, M>;
    let alpha = balance_scale_reduce(&h, loaded, &dummy_b, &dummy_c);

    // ---- Francis double-shift QR (francis_qr.wgsl) ----
    var ok = francis_qr(&h, &dummy_b, &dummy_c, false, loaded.finite);

    var er: array<REAL, N>;
    var ei: array<REAL, N>;
    block_eigenvalues(&h, &er, &ei);
    let zeta = min_damping(&er, &ei);
    let abscissa = unscale_eigenvalues(&er, &ei, alpha, &ok);
    let converged = ok;
    let stable = converged && abscissa < REAL(0.0);
    records[rec + 0u] = abscissa;
    records[rec + 1u] = zeta;
    records[rec + 2u] = select(REAL(0.0), REAL(1.0), stable);
    records[rec + 3u] = select(REAL(0.0), REAL(1.0), converged);
    write_eigenvalues(local, rec, &er, &ei);
}
