// frequency_response.wgsl — ride metrics from output frequency responses, one
// invocation per sweep point (runs after closed_loop_eigen.wgsl in the same
// submission and skips points that kernel found not stable).
//
// Why it exists: rms, peak PSD and ISO band margins need |y_i(jω̃)|² at a few
// hundred frequencies per point; the Hessenberg form makes each frequency O(n²)
// instead of the O(n³) of a dense solve. Its CPU twin is src/sweep/cpu.rs
// (complex LU per frequency), compared in tests/gpu_vs_cpu.rs.
//
// Per point, once:
//   A ← D⁻¹ A D, d ← D⁻¹ d, C ← C D              (balancing)
//   H = Qᵀ A Q, b = Qᵀ d, C ← C Q               (Householder Hessenberg)
// per frequency ω̃_f:
//   (jω̃ I − H) y = b                             (Gaussian elimination on the
//                                                 Hessenberg matrix, pivoting
//                                                 between rows k and k+1, then
//                                                 back substitution: O(n²))
//   PSD_i = psd_scale_i |Σ_j C_ij y_j|²
//   ms_i += w_f PSD_i;  band_bi += W_bf PSD_i (judged bands of f only)
// then rms_i = √ms_i, peak PSD and the index of its frequency (first arg-max;
// the host writes the f64 frequency of that index), and
// iso_margin_i = max_b √band_bi / limit_b. Flags: bit 1 = accel columns exist,
// bit 2 = iso columns exist.

//#include parametric_system.wgsl

const MAX_BAND_ACC: u32 = 256u;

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
    form_system(&delta, &s, (N + M) * N);

    var h: array<array<REAL, N>, N>;
    var c: array<array<REAL, N>, M>;
    var b: array<REAL, N>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            h[i][j] = s[i * N + j];
        }
        b[i] = data[P.d_noise + i];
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
        // Output rows not finite: no ride. rms_0 = −1 tells the host to
        // write every ride column absent (NaN).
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
    hessenberg(&h, &b, &c, true);

    let has_accel = (P.flags & 2u) != 0u;
    let has_iso = (P.flags & 4u) != 0u;
    var ms: array<REAL, M>;
    var peak: array<REAL, NA>;
    var peak_k: array<u32, NA>;   // index of the (first) peak frequency
    var band: array<REAL, MAX_BAND_ACC>;
    //#unroll
    for (var i = 0u; i < NA; i++) {
        peak[i] = -REAL(1.0);
    }

    for (var f = 0u; f < P.n_freq; f++) {
        let w = data[P.d_omega + f];
        // Current pivot row (cr + j ci) and its right-hand side.
        var cr: array<REAL, N>;
        var ci: array<REAL, N>;
        //#unroll
        for (var j = 0u; j < N; j++) {
            cr[j] = -h[0][j];
            ci[j] = REAL(0.0);
        }
        ci[0] = w;
        var rhs_r = b[0];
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
                nr[j] = -h[k1][j];
                ni[j] = REAL(0.0);
            }
            ni[k1] = w;
            var nrhs_r = b[k1];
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

        let wf = data[P.d_weight + f];
        var psd: array<REAL, M>;
        //#unroll
        for (var r = 0u; r < M; r++) {
            var zr = REAL(0.0);
            var zi = REAL(0.0);
            //#unroll
            for (var j = 0u; j < N; j++) {
                zr = zr + c[r][j] * yr[j];
                zi = zi + c[r][j] * yi[j];
            }
            psd[r] = data[P.d_psd_scale + r] * (zr * zr + zi * zi);
            ms[r] = ms[r] + wf * psd[r];
        }
        if (has_accel) {
            //#unroll
            for (var i = 0u; i < NA; i++) {
                let v = psd[min(i, M - 1u)];
                if (v > peak[i]) {
                    peak[i] = v;
                    peak_k[i] = f;
                }
            }
            if (has_iso) {
                let e0 = index[P.i_band_ptr + f];
                let e1 = index[P.i_band_ptr + f + 1u];
                for (var e = e0; e < e1; e++) {
                    let jb = index[P.i_band_idx + e];
                    let wb = data[P.d_band_w + e];
                    //#unroll
                    for (var i = 0u; i < NA; i++) {
                        let slot = jb * NA + i;
                        band[slot] = band[slot] + wb * psd[min(i, M - 1u)];
                    }
                }
            }
        }
    }

    //#unroll
    for (var r = 0u; r < M; r++) {
        records[rec + P.rms_off + r] = sqrt(ms[r]);
    }
    if (has_accel) {
        //#unroll
        for (var i = 0u; i < NA; i++) {
            records[rec + P.peak_off + i] = peak[i];
            records[rec + P.peak_freq_off + i] = REAL(peak_k[i]);
        }
        if (has_iso) {
            //#unroll
            for (var i = 0u; i < NA; i++) {
                var margin = REAL(0.0);
                for (var jb = 0u; jb < P.n_judged; jb++) {
                    let v = sqrt(band[jb * NA + i]) / data[P.d_limit + jb];
                    margin = max(margin, v);
                }
                records[rec + P.iso_off + i] = margin;
            }
        }
    }
}
