// subbox_vertices.wgsl — the vertex checks of `ridesweep certify`.
//
// CPU twin: src/robust/subbox.rs
//
// Why it exists: one branch-and-bound level of certify tests a batch of
// sub-boxes, each at its 2^d vertices; every vertex is independent, so the
// batch is one dispatch with one invocation per (sub-box, vertex). The CPU twin
// is `first_failing_vertex` in src/robust/subbox.rs, whose module doc states
// the test and why it is sound; this kernel does the same arithmetic in the
// same order:
//
//   A at the vertex from the multi-affine expansion, with the entrywise bound R
//   on its rounding; X = P A; H = −(X + Xᵀ); s = 2 (E_form + E_A + 4 γ_{N+2} tr H)
//   + tiny; Cholesky of H − s I. A vertex that fails lowers its sub-box's result
//   by atomicMin, so the host reads the first failing vertex index (0xFFFFFFFF:
//   every vertex passed), exactly what the CPU twin returns.
//
// The host builds it in f64 only (a proof needs f64 bounds); the loader's marker
// lines below are kept so that the same loader and validation test serve it.
// M, NA and HUGE are unused here.
alias REAL = f32;
const N: u32 = 8u;
const M: u32 = 8u;
const NA: u32 = 8u;
const EPS: REAL = REAL(1.1920928955078125e-7);
const HUGE: REAL = REAL(3.0e38);
const WG: u32 = 64u;

const NN: u32 = N * N;
const MAX_DELTAS: u32 = 65u;
const MAX_FREE: u32 = 20u;
const JOB_INDEX: u32 = 22u;      // per job in `index`: first vertex, free-axis count, 20 axes

// Mirrors `VertexParams` in src/eval/gpu/vertices.rs.
struct Params {
    n_jobs: u32,
    n_vars: u32,
    n_terms: u32,
    total: u32,       // invocations in the whole batch
    base: u32,        // first invocation of this dispatch
    row_width: u32,   // invocations per dispatch row
    d_centre: u32,    // offsets into `data`: z̄ per variable
    d_consts: u32,    // model_tol, tiny, pivot_max
    d_jobs: u32,      // per job: lo (n_vars), hi (n_vars), P (N·N)
    i_terms: u32,     // offsets into `index`: entry, variable bits 0–31, bits 32–63 per term
    i_per_entry: u32, // per entry the k of the γ_k bounding its rounding (N·N)
    i_jobs: u32,      // per job: JOB_INDEX values
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read> data: array<REAL>;   // Ā (N·N), then coefficients, …
@group(0) @binding(2) var<storage, read> index: array<u32>;   // variable maps (n_vars), then …
@group(0) @binding(3) var<storage, read_write> result: array<atomic<u32>>;

// The unit roundoff u = EPS / 2 (a function: naga does not fold f64 constants).
fn unit_roundoff() -> REAL {
    return EPS * REAL(0.5);
}

fn gamma(k: u32) -> REAL {
    let ku = REAL(k) * unit_roundoff();
    return ku / (REAL(1.0) - ku);
}

// δ = z − z̄ of variable k at parameter value x, and the bound on its rounding.
fn delta_of(k: u32, x: REAL) -> vec2<REAL> {
    var z = x;
    var ez = REAL(0.0);
    if (index[k] == 1u) {
        z = REAL(1.0) / x;
        ez = REAL(4.0) * unit_roundoff() * abs(z);
    }
    let d = z - data[P.d_centre + k];
    return vec2<REAL>(d, ez + REAL(2.0) * unit_roundoff() * (abs(d) + ez));
}

// The job of global vertex index g: the last one whose first vertex is ≤ g.
fn find_job(g: u32) -> u32 {
    var lo = 0u;
    var hi = P.n_jobs;
    while (hi - lo > 1u) {
        let mid = (lo + hi) / 2u;
        if (index[P.i_jobs + mid * JOB_INDEX] <= g) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

// δ and its rounding bound per variable at vertex v of the job: lo
// everywhere, hi on the free axes whose bit of v is set (delta[0] = 1).
fn vertex_deltas(ij: u32, dj: u32, v: u32, delta: ptr<function, array<REAL, MAX_DELTAS>>,
                 err: ptr<function, array<REAL, MAX_DELTAS>>) {
    let nv = P.n_vars;
    (*delta)[0] = REAL(1.0);
    (*err)[0] = REAL(0.0);
    for (var k = 0u; k < nv; k++) {
        let de = delta_of(k, data[dj + k]);
        (*delta)[k + 1u] = de.x;
        (*err)[k + 1u] = de.y;
    }
    let n_free = min(index[ij + 1u], MAX_FREE);
    for (var f = 0u; f < n_free; f++) {
        if (((v >> f) & 1u) == 1u) {
            let k = index[ij + 2u + f];
            let de = delta_of(k, data[dj + nv + k]);
            (*delta)[k + 1u] = de.x;
            (*err)[k + 1u] = de.y;
        }
    }
}

// A at the vertex into a, and the entrywise bound R on its rounding into r
// (from Σ|coef| g_a g_b and Σ|coef δ_a δ_b| per entry).
fn vertex_matrix(delta: ptr<function, array<REAL, MAX_DELTAS>>, err: ptr<function, array<REAL, MAX_DELTAS>>,
                 a: ptr<function, array<REAL, NN>>, r: ptr<function, array<REAL, NN>>) {
    var ex: array<REAL, NN>;
    for (var e = 0u; e < NN; e++) {
        let x = data[e];
        (*a)[e] = x;
        (*r)[e] = abs(x);
        ex[e] = abs(x);
    }
    for (var t = 0u; t < P.n_terms; t++) {
        let e = index[P.i_terms + 3u * t];
        // The term's variables (bit k: δ_k = delta[k + 1]), multiplied from the
        // highest down as the CPU twin does.
        var x = data[NN + t];
        var g = abs(x);
        for (var w = 1u; w < 3u; w++) {
            var m = index[P.i_terms + 3u * t + 3u - w];
            let base = 1u + 32u * (2u - w);
            while (m != 0u) {
                let k = firstLeadingBit(m);
                x = x * (*delta)[base + k];
                g = g * (abs((*delta)[base + k]) + (*err)[base + k]);
                m = m & ~(1u << k);
            }
        }
        (*a)[e] += x;
        (*r)[e] += g;
        ex[e] += abs(x);
    }
    let model_tol = data[P.d_consts];
    for (var e = 0u; e < NN; e++) {
        let propagated = max((*r)[e] - ex[e], REAL(0.0));
        let sum_rounding = gamma(index[P.i_per_entry + e]) * (*r)[e];
        (*r)[e] = REAL(1.01) * (propagated + sum_rounding) + model_tol;
    }
}

// tr H and the squared Frobenius norms of P, Ã and R.
struct FormNorms {
    tr: REAL,
    pf2: REAL,
    af2: REAL,
    rf2: REAL,
}

// X = P A (P symmetric: AᵀP = Xᵀ), H = −(X + Xᵀ) into h, with P at data[dp].
fn lyapunov_form(dp: u32, a: ptr<function, array<REAL, NN>>, r: ptr<function, array<REAL, NN>>,
                 h: ptr<function, array<REAL, NN>>) -> FormNorms {
    var x: array<REAL, NN>;
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            var s = REAL(0.0);
            //#unroll
            for (var k = 0u; k < N; k++) {
                s += data[dp + i * N + k] * (*a)[k * N + j];
            }
            x[i * N + j] = s;
        }
    }
    var tr = REAL(0.0);
    var pf = REAL(0.0);
    var af = REAL(0.0);
    var rf = REAL(0.0);
    //#unroll
    for (var i = 0u; i < N; i++) {
        //#unroll
        for (var j = 0u; j < N; j++) {
            (*h)[i * N + j] = -(x[i * N + j] + x[j * N + i]);
            let pij = data[dp + i * N + j];
            pf += pij * pij;
            af += (*a)[i * N + j] * (*a)[i * N + j];
            rf += (*r)[i * N + j] * (*r)[i * N + j];
        }
        tr += (*h)[i * N + i];
    }
    return FormNorms(tr, pf, af, rf);
}

// Whether the Cholesky factorisation of H − s I succeeds (in place, lower
// triangle, as `cholesky_succeeds`), s = 2 (E_form + E_A + 4 γ_{N+2} tr H) + tiny.
fn shifted_cholesky_succeeds(h: ptr<function, array<REAL, NN>>, nm: FormNorms) -> bool {
    let tiny = data[P.d_consts + 1u];
    let pivot_max = data[P.d_consts + 2u];
    var ok = nm.tr > REAL(0.0);
    if (ok) {
        let pf = sqrt(nm.pf2);
        let e_form = REAL(2.0) * gamma(N + 1u) * sqrt(nm.af2) * pf;
        let e_a = REAL(2.0) * pf * sqrt(nm.rf2);
        let shift = REAL(2.0) * (e_form + e_a + REAL(4.0) * gamma(N + 2u) * nm.tr) + tiny;
        //#unroll
        for (var i = 0u; i < N; i++) {
            (*h)[i * N + i] -= shift;
        }
        for (var j = 0u; j < N; j++) {
            var d = (*h)[j * N + j];
            for (var k = 0u; k < j; k++) {
                d -= (*h)[j * N + k] * (*h)[j * N + k];
            }
            if (!(d > REAL(0.0) && d <= pivot_max)) {
                ok = false;
                break;
            }
            let sd = sqrt(d);
            (*h)[j * N + j] = sd;
            for (var i = j + 1u; i < N; i++) {
                var s = (*h)[i * N + j];
                for (var k = 0u; k < j; k++) {
                    s -= (*h)[i * N + k] * (*h)[j * N + k];
                }
                (*h)[i * N + j] = s / sd;
            }
        }
    }
    return ok;
}

@compute @workgroup_size(WG)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let g = P.base + gid.y * P.row_width + gid.x;
    if (g >= P.total) {
        return;
    }
    let job = find_job(g);
    let ij = P.i_jobs + job * JOB_INDEX;
    let v = g - index[ij];
    // Only the first failing vertex matters.
    if (atomicLoad(&result[job]) < v) {
        return;
    }
    let dj = P.d_jobs + job * (2u * P.n_vars + NN);
    var delta: array<REAL, MAX_DELTAS>;
    var err: array<REAL, MAX_DELTAS>;
    vertex_deltas(ij, dj, v, &delta, &err);
    var a: array<REAL, NN>;
    var r: array<REAL, NN>;
    vertex_matrix(&delta, &err, &a, &r);
    var h: array<REAL, NN>;
    let nm = lyapunov_form(dj + 2u * P.n_vars, &a, &r, &h);
    if (!shifted_cholesky_succeeds(&h, nm)) {
        atomicMin(&result[job], v);
    }
}
