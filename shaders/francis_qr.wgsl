// francis_qr.wgsl — the Francis double-shift QR iteration shared by the
// eigen kernel and the ride kernel (the loader pastes it where a kernel says
// `//#include francis_qr.wgsl`, after parametric_system.wgsl).
//
// CPU twin: src/numeric/hqr.rs
//
// Why it exists: the eigen kernel needs the eigenvalues of the Hessenberg
// matrix; the ride kernel needs its real Schur form T = Zᵀ H Z with Zᵀ b and
// C Z, from which it takes the partial fractions of the PSD (modal_form.wgsl).
// One iteration serves both: every reflector of a step is applied to whole
// rows and columns of H (so H becomes T, not only a matrix with T's
// eigenvalues), and, with `with_io`, to io_b from the left and to io_c's rows from
// the right. Its CPU twin is src/numeric/hqr.rs (the same dlahqr-style iteration);
// the eigen kernel's doc states the deflation and shift rules.
//
// The window [l, hi] differs from lane to lane, so instead of indexing with l
// and hi every loop runs over all N rows/columns with a lane predicate, and
// reads at l or hi are select chains: all indices are constants after
// unrolling.

fn hget(h: ptr<function, array<array<REAL, N>, N>>, i: u32, j: u32) -> REAL {
    return (*h)[min(i, N - 1u)][min(j, N - 1u)];
}

// Reduce the Hessenberg matrix `h` to real Schur form in place (1 × 1 and
// 2 × 2 diagonal blocks, the negligible subdiagonals set to zero). False if
// the iteration cap was reached first (`start_ok` false skips it).
fn francis_qr(
    h: ptr<function, array<array<REAL, N>, N>>,
    io_b: ptr<function, array<REAL, N>>,
    io_c: ptr<function, array<array<REAL, N>, M>>,
    with_io: bool,
    start_ok: bool,
) -> bool {
    var hi = i32(N) - 1;
    var iter = 0u;
    var its = 0u;
    var ok = start_ok;
    loop {
        if (!ok || hi < 1) {
            break;
        }
        // Deflation: zero every negligible subdiagonal in the window and
        // find the start l of the unreduced block ending at hi.
        var l = 0;
        //#unroll
        for (var k = 0u; k < N; k++) {
            let km = max(k, 1u) - 1u;
            if (k >= 1u && i32(k) <= hi) {
                let sub = abs((*h)[k][km]);
                var tst = abs((*h)[km][km]) + abs((*h)[k][k]);
                if (tst == REAL(0.0)) {
                    tst = REAL(1.0);
                }
                if (sub <= EPS * tst) {
                    (*h)[k][km] = REAL(0.0);
                    l = i32(k);
                }
            }
        }
        if (l >= hi - 1) {
            // 1×1 (l = hi) or 2×2 (l = hi − 1) block converged.
            hi = l - 1;
            its = 0u;
            continue;
        }
        if (iter >= P.max_iter) {
            ok = false;
            break;
        }
        iter = iter + 1u;
        its = its + 1u;

        // Shifts: eigenvalues of the trailing 2×2 of the window, through
        // tr = σ1 + σ2 and det = σ1 σ2 (exceptional shifts as in LAPACK dlahqr).
        var h00 = REAL(0.0);
        var h01 = REAL(0.0);
        var h10 = REAL(0.0);
        var h11 = REAL(0.0);
        var h21 = REAL(0.0);
        var tr = REAL(0.0);
        var det = REAL(0.0);
        var exc = REAL(0.0);
        //#unroll
        for (var k = 0u; k < N; k++) {
            if (i32(k) == l) {
                h00 = (*h)[k][k];
                h01 = hget(h, k, k + 1u);
                h10 = hget(h, k + 1u, k);
                h11 = hget(h, k + 1u, k + 1u);
                h21 = hget(h, k + 2u, k + 1u);
            }
            if (k >= 1u && i32(k) == hi) {
                let a = (*h)[k - 1u][k - 1u];
                let b = (*h)[k - 1u][k];
                let c = (*h)[k][k - 1u];
                let d = (*h)[k][k];
                tr = a + d;
                det = a * d - b * c;
                // A real pair of shifts collapses to the one nearer d, used
                // twice (LAPACK dlahqr): the two real eigenvalues of the
                // trailing 2×2 as shifts converge very slowly on some TRACV
                // closed loops (187 iterations in f32 against 4).
                let half = REAL(0.5) * (a - d);
                let disc = half * half + b * c;
                if (disc > REAL(0.0)) {
                    let r = sqrt(disc);
                    let mid = REAL(0.5) * (a + d);
                    var sigma = mid + r;
                    if (abs(mid - r - d) < abs(mid + r - d)) {
                        sigma = mid - r;
                    }
                    tr = REAL(2.0) * sigma;
                    det = sigma * sigma;
                }
                if (its % 20u == 0u) {
                    var e2 = REAL(0.0);
                    if (k >= 2u) {
                        e2 = abs((*h)[k - 1u][max(k, 2u) - 2u]);
                    }
                    exc = abs(c) + e2;
                    let x = REAL(0.75) * exc + d;
                    tr = REAL(2.0) * x;
                    det = x * x + REAL(0.4375) * exc * exc;
                }
            }
        }
        if (its % 20u == 10u) {
            let e = abs(h10) + abs(h21);
            let x = REAL(0.75) * e + h00;
            tr = REAL(2.0) * x;
            det = x * x + REAL(0.4375) * e * e;
        }
        // First column of (H − σ1)(H − σ2) at row l.
        var px = h00 * h00 + h01 * h10 - tr * h00 + det;
        var py = h10 * (h00 + h11 - tr);
        var pz = h10 * h21;

        // Chase the bulge: reflector k acts on rows/columns k, k+1, k+2.
        // (Loops run over all N with constant guards so that the driver's
        // unroller sees trip count = array size; k1, k2, km are clamped so
        // that no index is out of range even in the folded-away branches.)
        //#unroll
        for (var k = 0u; k < N; k++) {
            if (k + 1u < N) {
                let k1 = min(k + 1u, N - 1u);
                let k2 = min(k + 2u, N - 1u);
                let km = max(k, 1u) - 1u;
                let three = k + 2u < N;
                let in_window = i32(k) >= l && i32(k) < hi;
                let has3 = i32(k) + 1 < hi;
                if (i32(k) > l) {
                    px = (*h)[k][km];
                    py = (*h)[k1][km];
                    pz = select(REAL(0.0), (*h)[k2][km], three);
                }
                if (!has3) {
                    pz = REAL(0.0);
                }
                let sc = abs(px) + abs(py) + abs(pz);
                if (in_window && sc > REAL(0.0)) {
                    let x = px / sc;
                    let y = py / sc;
                    let z = pz / sc;
                    var nrm = sqrt(x * x + y * y + z * z);
                    if (x < REAL(0.0)) {
                        nrm = -nrm;
                    }
                    if (i32(k) > l) {
                        (*h)[k][km] = -nrm * sc;
                        (*h)[k1][km] = REAL(0.0);
                        if (three) {
                            (*h)[k2][km] = REAL(0.0);
                        }
                    }
                    // P = I − u wᵀ with u = (x + nrm, y, z)/nrm and
                    // w = (1, y, z)/(x + nrm): NR's hqr form of the 3×3
                    // Householder reflector.
                    let p0 = x + nrm;
                    let vx = p0 / nrm;
                    let vy = y / nrm;
                    let vz = z / nrm;
                    let q = y / p0;
                    let r = z / p0;
                    // Rows k..k+2, columns k.. (column k−1 was set exactly above).
                    //#unroll
                    for (var j = 0u; j < N; j++) {
                        if (j >= k) {
                            var t = (*h)[k][j] + q * (*h)[k1][j];
                            if (three) {
                                t = t + r * (*h)[k2][j];
                            }
                            (*h)[k][j] = (*h)[k][j] - t * vx;
                            (*h)[k1][j] = (*h)[k1][j] - t * vy;
                            if (three) {
                                (*h)[k2][j] = (*h)[k2][j] - t * vz;
                            }
                        }
                    }
                    if (with_io) {
                        var t = (*io_b)[k] + q * (*io_b)[k1];
                        if (three) {
                            t = t + r * (*io_b)[k2];
                        }
                        (*io_b)[k] = (*io_b)[k] - t * vx;
                        (*io_b)[k1] = (*io_b)[k1] - t * vy;
                        if (three) {
                            (*io_b)[k2] = (*io_b)[k2] - t * vz;
                        }
                        //#unroll
                        for (var o = 0u; o < M; o++) {
                            var tc = vx * (*io_c)[o][k] + vy * (*io_c)[o][k1];
                            if (three) {
                                tc = tc + vz * (*io_c)[o][k2];
                            }
                            (*io_c)[o][k] = (*io_c)[o][k] - tc;
                            (*io_c)[o][k1] = (*io_c)[o][k1] - tc * q;
                            if (three) {
                                (*io_c)[o][k2] = (*io_c)[o][k2] - tc * r;
                            }
                        }
                    }
                    // Columns k..k+2, rows 0..k+3 (below that they are zero).
                    //#unroll
                    for (var i = 0u; i < N; i++) {
                        if (i <= k + 3u) {
                            var t = vx * (*h)[i][k] + vy * (*h)[i][k1];
                            if (three) {
                                t = t + vz * (*h)[i][k2];
                            }
                            (*h)[i][k] = (*h)[i][k] - t;
                            (*h)[i][k1] = (*h)[i][k1] - t * q;
                            if (three) {
                                (*h)[i][k2] = (*h)[i][k2] - t * r;
                            }
                        }
                    }
                }
            }
        }
    }
    return ok;
}
