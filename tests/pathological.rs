//! Pathological models on both backends: no panic, no hang, `converged = 0`
//! exactly where due, and NaN only in the documented "absent" columns.
//!
//! Every case is a [`ParametricSystem`] built here with one swept parameter
//! (an identity variable whose terms, if any, shift or perturb A, or a
//! reciprocal variable that makes an entry 1/0), evaluated at a few sample
//! points on the CPU backend and on the GPU backend in f32 and f64 (when the
//! adapter has SHADER_F64), with eigenvalues and ride metrics
//! on. Each evaluation runs on its own thread and must return within
//! [`TIMEOUT`].
//!
//! Checks on every record:
//! * the call returns Ok; `stable` and `converged` are 0 or 1;
//! * each point says per backend (cpu, gpu f32, gpu f64) whether it must
//!   converge, must be flagged or may do either ([`Conv`], default: every
//!   backend must converge; the case comment says why where not): a flag where
//!   convergence is due fails, and so does convergence where a flag is due
//!   (matrices that are not finite, 1/0 and ∞ − ∞; entries beyond the caps;
//!   more QR iterations needed than the cap);
//! * `converged = 0` ⇒ `stable = 0`, and spectral_abscissa, min_damping, the
//!   eigenvalue and ride columns are NaN;
//! * `converged = 1` ⇒ spectral_abscissa and eigenvalues are numbers,
//!   `stable = (abscissa < 0)`, and each eigenvalue is within `tol` of the exact
//!   one (matched as sets). With ε the precision's machine epsilon, n the
//!   state count, ν the Frobenius norm of the matrix the kernels iterate on
//!   (the balanced matrix for badly scaled ones, as the case states) and k the
//!   largest Jordan block of the eigenvalue, a backward error δ = 16·n·ε·ν
//!   moves it by at most about (δ·ν^(k−1))^(1/k) (k = 1: δ); `tol` is 4× that,
//!   with n·η added to δ for the precision's underflow threshold η (the
//!   smallest normal number: f32 holds a 1e-170 entry as 0),
//!   times the case's eigenvector-conditioning factor κ^(1/k) (the companion
//!   matrix's Jordan basis is a confluent Vandermonde matrix);
//! * where the exact spectral abscissa α is farther than `tol` from 0, `stable`
//!   of a converged point is the exact classification (so CPU and GPU agree on
//!   every well-conditioned case);
//! * a stable point has no NaN ride column; a point whose output rows are not
//!   finite has every ride column absent;
//! * CPU and GPU ride metrics agree (relative 64·ε·(1 + ν/|α|)) where both are
//!   stable on a case marked well conditioned.
//!
//! Each test runs as `NAME::cpu`, `NAME::gpu_f32` and `NAME::gpu_f64`
//! (`common::backend_tests!`). Without a GPU adapter the GPU tests print
//! "SKIPPED: no Vulkan adapter" and pass, unless `RIDESWEEP_REQUIRE_GPU=1`,
//! when they fail.
mod common;

use common::TestBackend;
use ridesweep::eval::gpu::{GpuError, Precision};
use ridesweep::eval::metrics::{MetricSpec, PointSet, RecordLayout, RideSpec};
use ridesweep::family::parametric::{ParametricSystem, Term, VarMap};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Longest any single evaluation may take (lavapipe compiles the kernels of a
/// new size on first use, a few seconds).
const TIMEOUT: Duration = Duration::from_secs(60);

/// Run `f` on its own thread; fail if it panics or does not return in time.
fn with_timeout<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    let start = Instant::now();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(TIMEOUT) {
        Ok(v) => v,
        Err(mpsc::RecvTimeoutError::Timeout) => {
            panic!("{what}: no result after {:?} (hang)", start.elapsed())
        }
        Err(mpsc::RecvTimeoutError::Disconnected) => panic!("{what}: the evaluation panicked"),
    }
}

/// What is exactly known about one point.
#[derive(Clone, Debug)]
struct Truth {
    /// Exact eigenvalues of A(p); None when A(p) is not finite.
    eigs: Option<Vec<(f64, f64)>>,
    /// Largest Jordan block (1 = semisimple).
    jordan: usize,
    /// ν: the norm the backward error is relative to.
    norm: f64,
    /// Eigenvector-basis conditioning factor κ (1 for orthogonal similarity).
    kappa: f64,
    /// What each backend must do with it (converge, flag, either).
    conv: Conv,
    /// Ride columns must be absent (output rows not finite).
    ride_absent: bool,
}

/// What one backend must do with a point.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Expect {
    /// `converged = 1` (and then every check on the values).
    Converge,
    /// `converged = 0`.
    Flag,
    /// Either is honest (the case says why); a converged record is still
    /// checked against the exact eigenvalues.
    Either,
}
use Expect::{Converge, Either, Flag};

/// [`Expect`] per backend: the CPU reference (f64, nalgebra Schur then the
/// exceptional-shift QR of `numeric::hqr`), the GPU kernel in f32 and in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Conv {
    cpu: Expect,
    f32: Expect,
    f64: Expect,
}

impl Conv {
    /// Every backend must converge.
    const ALL: Conv = Conv {
        cpu: Converge,
        f32: Converge,
        f64: Converge,
    };
    /// Every backend must flag.
    const FLAG: Conv = Conv {
        cpu: Flag,
        f32: Flag,
        f64: Flag,
    };
    fn of(self, backend: TestBackend) -> Expect {
        match backend {
            TestBackend::Cpu => self.cpu,
            TestBackend::Gpu(Precision::F32) => self.f32,
            TestBackend::Gpu(Precision::F64) => self.f64,
        }
    }
}

struct Case {
    name: String,
    sys: ParametricSystem,
    spec: MetricSpec,
    params: Vec<f64>,
    truth: Vec<Truth>,
    /// Compare ride metrics between backends (well-conditioned stable points).
    compare_ride: bool,
}

fn ride_spec() -> RideSpec {
    RideSpec::new(
        (1e-6, 10.0),
        2.0 * std::f64::consts::PI,
        vec![1.0],
        1,
        &[(1e-6, 1.0, 0.5), (1.0, 10.0, 0.0)],
        None,
    )
    .unwrap()
}

fn spec(n: usize, max_qr_iterations: u32) -> MetricSpec {
    MetricSpec {
        eigenvalues: true,
        ride: Some(ride_spec()),
        max_qr_iterations: if max_qr_iterations == 0 {
            30 * n as u32
        } else {
            max_qr_iterations
        },
    }
}

/// [A; C] with C = one output row (1, ½, ⅓, …), d = ones, one identity
/// variable (centre 0) and the given terms.
fn system(n: usize, a: &[f64], var: VarMap, terms: Vec<Term>) -> ParametricSystem {
    assert_eq!(a.len(), n * n);
    let mut nominal = a.to_vec();
    nominal.extend((0..n).map(|j| 1.0 / (j + 1) as f64));
    ParametricSystem {
        programs: Default::default(),
        n_states: n,
        n_outputs: 1,
        nominal,
        noise: vec![1.0; n],
        vars: vec![(var, 0.0)],
        terms,
    }
}

/// A += p·I.
fn shift_terms(n: usize) -> Vec<Term> {
    (0..n)
        .map(|i| Term::linear((i * n + i) as u32, 0, 1.0))
        .collect()
}

/// Orthogonal Householder matrix I − 2 v vᵀ / vᵀv, v = (1, −2, 3, −4, …) + e_0.
fn orthogonal(n: usize) -> Vec<f64> {
    let v: Vec<f64> = (0..n)
        .map(|i| {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            s * (i + 1) as f64 + if i == 0 { 1.5 } else { 0.0 }
        })
        .collect();
    let vv: f64 = v.iter().map(|x| x * x).sum();
    let mut q = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            q[i * n + j] = f64::from(u8::from(i == j)) - 2.0 * v[i] * v[j] / vv;
        }
    }
    q
}

fn matmul(n: usize, a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut c = vec![0.0; n * n];
    for i in 0..n {
        for k in 0..n {
            for j in 0..n {
                c[i * n + j] += a[i * n + k] * b[k * n + j];
            }
        }
    }
    c
}

fn transpose(n: usize, a: &[f64]) -> Vec<f64> {
    (0..n * n).map(|k| a[(k % n) * n + k / n]).collect()
}

/// Q B Qᵀ with the orthogonal Q of [`orthogonal`].
fn rotate(n: usize, b: &[f64]) -> Vec<f64> {
    let q = orthogonal(n);
    matmul(n, &matmul(n, &q, b), &transpose(n, &q))
}

fn frobenius(a: &[f64]) -> f64 {
    a.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn jordan(n: usize, lambda: f64) -> Vec<f64> {
    let mut a = vec![0.0; n * n];
    for i in 0..n {
        a[i * n + i] = lambda;
        if i + 1 < n {
            a[i * n + i + 1] = 1.0;
        }
    }
    a
}

fn diag(d: &[f64]) -> Vec<f64> {
    let n = d.len();
    let mut a = vec![0.0; n * n];
    for (i, &v) in d.iter().enumerate() {
        a[i * n + i] = v;
    }
    a
}

fn truth(eigs: Vec<(f64, f64)>, jordan: usize, norm: f64) -> Truth {
    Truth {
        eigs: Some(eigs),
        jordan,
        norm,
        kappa: 1.0,
        conv: Conv::ALL,
        ride_absent: false,
    }
}

/// `t` with the per-backend expectation `conv`.
fn expect(mut t: Truth, conv: Conv) -> Truth {
    t.conv = conv;
    t
}

fn flagged() -> Truth {
    Truth {
        eigs: None,
        jordan: 1,
        norm: 1.0,
        kappa: 1.0,
        conv: Conv::FLAG,
        ride_absent: true,
    }
}

fn real(v: &[f64]) -> Vec<(f64, f64)> {
    v.iter().map(|&x| (x, 0.0)).collect()
}

fn cases() -> Vec<Case> {
    let mut out = Vec::new();
    let mut add = |name: &str,
                   sys: ParametricSystem,
                   max_iter: u32,
                   params: Vec<f64>,
                   truth: Vec<Truth>,
                   compare_ride: bool| {
        let n = sys.n_states;
        out.push(Case {
            name: name.to_string(),
            sys,
            spec: spec(n, max_iter),
            params,
            truth,
            compare_ride,
        });
    };

    // ---- defective eigenvalues: Jordan blocks, shifted through 0 by p ----
    let ps = vec![0.0, 1.0, 1.5];
    let a = jordan(2, -1.0);
    let t = ps
        .iter()
        .map(|p| truth(real(&[p - 1.0; 2]), 2, frobenius(&a) + 2.0 * p))
        .collect();
    add(
        "jordan2 [[-1,1],[0,-1]] + pI",
        system(2, &a, VarMap::Identity, shift_terms(2)),
        0,
        ps.clone(),
        t,
        false,
    );
    // A gust filter's double real pole beside a simple one, in a rotated basis
    // (so that rounding splits it).
    let mut a = jordan(3, -2.0);
    a[5] = 0.0;
    a[8] = -0.5;
    let a = rotate(3, &a);
    let t = ps
        .iter()
        .map(|p| {
            truth(
                real(&[p - 2.0, p - 2.0, p - 0.5]),
                2,
                frobenius(&a) + 3.0 * p,
            )
        })
        .collect();
    add(
        "double pole Q [[-2,1,0],[0,-2,0],[0,0,-0.5]] Q' + pI",
        system(3, &a, VarMap::Identity, shift_terms(3)),
        0,
        ps.clone(),
        t,
        false,
    );
    let a = rotate(4, &jordan(4, -1.0));
    let t = ps
        .iter()
        .map(|p| truth(real(&[p - 1.0; 4]), 4, frobenius(&a) + 2.0 * p))
        .collect();
    add(
        "jordan4 Q J4(-1) Q' + pI",
        system(4, &a, VarMap::Identity, shift_terms(4)),
        0,
        ps.clone(),
        t,
        false,
    );
    let a = rotate(6, &jordan(6, 0.0));
    let t = vec![truth(real(&[0.0; 6]), 6, frobenius(&a))];
    add(
        "nilpotent Q J6(0) Q'",
        system(6, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        t,
        false,
    );

    // ---- repeated roots ----
    let a = diag(&[-2.0; 4]);
    add(
        "diag(-2,-2,-2,-2)",
        system(4, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[-2.0; 4]), 1, 4.0)],
        true,
    );
    let a = rotate(6, &diag(&[-2.0, -2.0, -2.0, -1.0, -1.0, -1.0]));
    add(
        "Q diag(-2,-2,-2,-1,-1,-1) Q'",
        system(6, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(
            real(&[-2.0, -2.0, -2.0, -1.0, -1.0, -1.0]),
            1,
            frobenius(&a),
        )],
        true,
    );
    // Companion matrix of (s+1)^6 = s^6 + 6s^5 + 15s^4 + 20s^3 + 15s^2 + 6s + 1.
    let coef = [6.0, 15.0, 20.0, 15.0, 6.0, 1.0];
    let mut a = vec![0.0; 36];
    for j in 0..6 {
        a[j] = -coef[j];
    }
    for i in 1..6 {
        a[i * 6 + i - 1] = 1.0;
    }
    let mut t = truth(real(&[-1.0; 6]), 6, frobenius(&a));
    t.kappa = 1e3;
    add(
        "companion (s+1)^6",
        system(6, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![t],
        false,
    );

    // ---- huge and tiny entries ----
    // D B D⁻¹, D = diag(1e15, 1e-15): entries 1e30 and 1e-30, balanced B.
    let b = [0.5, 1.0, -1.0, -1.0];
    let a = [0.5, 1e30, -1e-30, -1.0];
    // λ² + 0.5λ + 0.5 = 0.
    let w = 0.4375f64.sqrt();
    let e = vec![(-0.25, w), (-0.25, -w)];
    add(
        "[[0.5,1e30],[-1e-30,-1]]",
        system(2, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(e, 1, frobenius(&b))],
        false,
    );
    // 4×4: D (Q B Qᵀ) D⁻¹, D = diag(1e-15, 1e-5, 1e5, 1e15), λ(B) = {−1, −2, −0.5 ± j}.
    let mut blk = diag(&[-1.0, -2.0, -0.5, -0.5]);
    blk[2 * 4 + 3] = 1.0;
    blk[3 * 4 + 2] = -1.0;
    let b = rotate(4, &blk);
    let d = [1e-15, 1e-5, 1e5, 1e15];
    let a: Vec<f64> = (0..16).map(|k| b[k] * d[k / 4] / d[k % 4]).collect();
    add(
        "D (Q B Q') D^-1, entries 1e-30..1e30",
        system(4, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(
            vec![(-0.5, 1.0), (-0.5, -1.0), (-1.0, 0.0), (-2.0, 0.0)],
            1,
            4.0 * frobenius(&b),
        )],
        true,
    );
    // Beyond the entry caps: every backend flags an entry beyond 1e150 (the
    // CPU's MAX_ENTRY and the f64 kernel's HUGE, whose squares still fit) and
    // f32 cannot hold 1e200 at all.
    let a = [-1.0, 1e200, 0.0, -2.0];
    add(
        "[[-1,1e200],[0,-2]]",
        system(2, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![expect(truth(real(&[-1.0, -2.0]), 1, 3.0), Conv::FLAG)],
        false,
    );
    // 1e100 is within the f64 caps (must converge, exactly) but beyond f32's
    // range (∞ in the f32 kernel's A: must flag).
    let a = [-1.0, 1e100, -1e-100, -1.0];
    add(
        "[[-1,1e100],[-1e-100,-1]]",
        system(2, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![expect(
            truth(vec![(-1.0, 1.0), (-1.0, -1.0)], 1, 2.0),
            Conv {
                f32: Flag,
                ..Conv::ALL
            },
        )],
        false,
    );
    // Uniformly tiny: every eigenvalue 1e-170·(−1 ± j), (−2): squares underflow.
    let s = 1e-170;
    let a = [-s, s, 0.0, -s, -s, 0.0, 0.0, 0.0, -2.0 * s];
    add(
        "1e-170 * [[-1,1,0],[-1,-1,0],[0,0,-2]]",
        system(3, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(vec![(-s, s), (-s, -s), (-2.0 * s, 0.0)], 1, 3.0 * s)],
        false,
    );
    let s = 1e18;
    let a = [-s, s, 0.0, -s, -s, 0.0, 0.0, 0.0, -2.0 * s];
    add(
        "1e18 * [[-1,1,0],[-1,-1,0],[0,0,-2]]",
        system(3, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(vec![(-s, s), (-s, -s), (-2.0 * s, 0.0)], 1, 3.0 * s)],
        true,
    );

    // ---- singular A ----
    // [[-1,1],[p,-1]]: p = 1 singular (λ = 0, −2), 0.99 nearly (−0.005), 1.01 unstable.
    let a = [-1.0, 1.0, 0.0, -1.0];
    let terms = vec![Term::linear(2, 0, 1.0)];
    let ps = vec![1.0, 0.99, 1.01];
    let t = ps
        .iter()
        .map(|&p: &f64| truth(real(&[-1.0 + p.sqrt(), -1.0 - p.sqrt()]), 1, 2.0))
        .collect();
    add(
        "[[-1,1],[p,-1]] singular at p = 1",
        system(2, &a, VarMap::Identity, terms),
        0,
        ps,
        t,
        true,
    );
    let mut a = diag(&[0.0, -1.0, -2.0]);
    a[1] = 1.0;
    a[5] = 1.0;
    add(
        "triangular with λ = 0",
        system(3, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[0.0, -1.0, -2.0]), 1, frobenius(&a))],
        false,
    );
    let a = rotate(4, &diag(&[0.0, -1.0, -2.0, -3.0]));
    add(
        "Q diag(0,-1,-2,-3) Q'",
        system(4, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[0.0, -1.0, -2.0, -3.0]), 1, frobenius(&a))],
        false,
    );
    let a = rotate(4, &diag(&[-1e-6, -1.0, -2.0, -3.0]));
    add(
        "Q diag(-1e-6,-1,-2,-3) Q' (ω near 0)",
        system(4, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[-1e-6, -1.0, -2.0, -3.0]), 1, frobenius(&a))],
        false,
    );

    // ---- zero and non-finite matrices ----
    add(
        "zero 3x3",
        system(3, &[0.0; 9], VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[0.0; 3]), 1, 1.0)],
        false,
    );
    // Reciprocal variable, A[0][0] += 1/p: p = 0 → ∞, p = 1 → finite.
    let mut blk = diag(&[-1.0, -2.0, -3.0]);
    blk[1] = 0.5;
    let terms = vec![Term::linear(0, 0, 1.0)];
    let fin = truth(real(&[0.0, -2.0, -3.0]), 1, 4.0);
    add(
        "A[0][0] += 1/p",
        system(3, &blk, VarMap::Reciprocal, terms),
        0,
        vec![0.0, 1.0],
        vec![flagged(), fin],
        false,
    );
    // ∞ − ∞ = NaN in A[1][1].
    let terms = vec![Term::linear(4, 0, 1.0), Term::linear(4, 0, -1.0)];
    add(
        "A[1][1] += 1/p - 1/p (NaN)",
        system(3, &blk, VarMap::Reciprocal, terms),
        0,
        vec![0.0],
        vec![flagged()],
        false,
    );
    // Output row only: C[0][1] += 1/p, A finite and stable.
    let terms = vec![Term::linear(10, 0, 1.0)];
    let mut t = truth(real(&[-1.0, -2.0, -3.0]), 1, 4.0);
    t.ride_absent = true;
    add(
        "C[0][1] += 1/p",
        system(3, &blk, VarMap::Reciprocal, terms),
        0,
        vec![0.0],
        vec![t],
        false,
    );

    // ---- QR stalls and iteration caps ----
    // Plain Francis QR stalls on these (the standard shifts reproduce the
    // matrix); every backend must converge: the kernel and `numeric::hqr`
    // (the CPU's second algorithm, behind nalgebra's Schur) have exceptional
    // shifts.
    let a = [0.0, 1.0, 1.0, 0.0];
    add(
        "[[0,1],[1,0]]",
        system(2, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(real(&[1.0, -1.0]), 1, 2f64.sqrt())],
        false,
    );
    let cyc = |n: usize| {
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            a[((i + 1) % n) * n + i] = 1.0;
        }
        a
    };
    let roots = |n: usize| -> Vec<(f64, f64)> {
        (0..n)
            .map(|k| {
                let t = 2.0 * std::f64::consts::PI * k as f64 / n as f64;
                (t.cos(), t.sin())
            })
            .collect()
    };
    for n in [3, 4, 6] {
        let name = format!("cyclic permutation {n}x{n}");
        add(
            &name,
            system(n, &cyc(n), VarMap::Identity, vec![]),
            0,
            vec![0.0],
            vec![truth(roots(n), 1, (n as f64).sqrt())],
            false,
        );
    }
    // Two equal rotation blocks (repeated complex pair, orthogonal matrix).
    let (c, s) = (0.6, 0.8);
    let mut a = vec![0.0; 16];
    for k in [0, 2] {
        a[k * 4 + k] = c;
        a[k * 4 + k + 1] = -s;
        a[(k + 1) * 4 + k] = s;
        a[(k + 1) * 4 + k + 1] = c;
    }
    let rot_eigs = vec![(c, s), (c, s), (c, -s), (c, -s)];
    add(
        "two equal rotations",
        system(4, &a, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(rot_eigs.clone(), 1, 2.0)],
        false,
    );
    let b = rotate(4, &a);
    add(
        "Q (two equal rotations) Q'",
        system(4, &b, VarMap::Identity, vec![]),
        0,
        vec![0.0],
        vec![truth(rot_eigs.clone(), 1, 2.0)],
        false,
    );
    // max_qr_iterations = 1: block-diagonal needs no Francis step, but whether
    // a backend deflates the exact zero subdiagonal before its first step
    // (or counts a deflation pass as an iteration) is its own business: either
    // is honest on every backend. A general 6×6 needs several steps (must be
    // flagged everywhere).
    add(
        "two equal rotations, cap 1",
        system(4, &a, VarMap::Identity, vec![]),
        1,
        vec![0.0],
        vec![expect(
            truth(rot_eigs, 1, 2.0),
            Conv {
                cpu: Either,
                f32: Either,
                f64: Either,
            },
        )],
        false,
    );
    let mut blk = diag(&[-1.0, -2.0, -0.5, -0.5, 0.3, -3.0]);
    blk[2 * 6 + 3] = 2.0;
    blk[3 * 6 + 2] = -2.0;
    blk[1] = 1.0;
    let v: Vec<f64> = (0..36)
        .map(|k| {
            if k / 6 == k % 6 {
                2.0
            } else {
                ((k * 7) % 5) as f64 * 0.2 - 0.4
            }
        })
        .collect();
    let vi = nalgebra::DMatrix::from_row_slice(6, 6, &v)
        .try_inverse()
        .unwrap();
    let vi: Vec<f64> = (0..36).map(|k| vi[(k / 6, k % 6)]).collect();
    let a = matmul(6, &matmul(6, &v, &blk), &vi);
    let mut t = truth(vec![], 1, frobenius(&a));
    t.conv = Conv::FLAG;
    t.eigs = None;
    t.ride_absent = true;
    add(
        "general 6x6, cap 1",
        system(6, &a, VarMap::Identity, vec![]),
        1,
        vec![0.0],
        vec![t],
        false,
    );
    out
}

fn evaluate(case: &Case, backend: TestBackend) -> Vec<f64> {
    let layout = RecordLayout::new(case.sys.n_states, case.sys.n_outputs, &case.spec);
    let len = case.params.len() * layout.len();
    let (sys, spec, params) = (case.sys.clone(), case.spec.clone(), case.params.clone());
    let what = format!("{} on {}", case.name, backend.name());
    let what2 = what.clone();
    with_timeout(&what, move || {
        let mut out = vec![0.0; len];
        let points = PointSet::Samples { params: &params };
        backend
            .evaluate(&sys, &spec, &points, &mut out)
            .unwrap_or_else(|e| panic!("{what2}: {e}"));
        out
    })
}

/// Checks one record against the truth; returns failure messages.
fn check(case: &Case, backend: TestBackend, i: usize, rec: &[f64], t: &Truth) -> Vec<String> {
    let layout = RecordLayout::new(case.sys.n_states, case.sys.n_outputs, &case.spec);
    let n = case.sys.n_states;
    let eps = backend.epsilon();
    let mut bad = Vec::new();
    let mut fail =
        |m: String| bad.push(format!("{} [{}] point {i}: {m}", case.name, backend.name()));
    let (abscissa, zeta) = (
        rec[RecordLayout::SPECTRAL_ABSCISSA],
        rec[RecordLayout::MIN_DAMPING],
    );
    let (stable, converged) = (rec[RecordLayout::STABLE], rec[RecordLayout::CONVERGED]);
    if !(stable == 0.0 || stable == 1.0) || !(converged == 0.0 || converged == 1.0) {
        fail(format!("stable {stable} converged {converged} not 0/1"));
        return bad;
    }
    let eig_off = layout.eigenvalues.expect("eigenvalues requested");
    let ride = layout.ride_start().expect("ride requested")..layout.len();
    let want = t.conv.of(backend);
    if converged == 0.0 && want == Converge {
        fail(format!(
            "converged = 0 where this backend must converge: {rec:?}"
        ));
    }
    if converged == 0.0 {
        if stable != 0.0 {
            fail("stable without convergence".into());
        }
        let absent = std::iter::once(abscissa)
            .chain(std::iter::once(zeta))
            .chain(rec[eig_off..eig_off + 2 * n].iter().copied())
            .chain(rec[ride.clone()].iter().copied());
        if absent.clone().any(|v| !v.is_nan()) {
            fail(format!("not converged but values present: {:?}", rec));
        }
        return bad;
    }
    if want == Flag {
        fail(format!("converged = 1 where converged = 0 is due: {rec:?}"));
        return bad;
    }
    let computed: Vec<(f64, f64)> = (0..n)
        .map(|k| (rec[eig_off + 2 * k], rec[eig_off + 2 * k + 1]))
        .collect();
    if abscissa.is_nan() || computed.iter().any(|e| e.0.is_nan() || e.1.is_nan()) {
        fail(format!("converged but NaN abscissa/eigenvalue: {rec:?}"));
        return bad;
    }
    if stable != f64::from(u8::from(abscissa < 0.0)) {
        fail(format!("stable {stable} but abscissa {abscissa}"));
    }
    if zeta.is_nan() {
        let oscillatory = computed.iter().any(|e| e.1 != 0.0);
        let radius = computed.iter().map(|e| e.0.hypot(e.1)).fold(0.0, f64::max);
        // Oscillatory beyond doubt: off the real axis by more than twice the
        // band of metrics::REAL_AXIS_SQRT_EPS.
        let beyond =
            |e: &(f64, f64)| e.1.abs() > (1e-6 * radius).max(16.0 * eps.sqrt() * e.0.hypot(e.1));
        if oscillatory && computed.iter().any(beyond) {
            fail(format!(
                "min_damping NaN with oscillatory eigenvalues {computed:?}"
            ));
        }
    } else if !(-1.0..=1.0).contains(&zeta) {
        fail(format!("min_damping {zeta} outside [-1, 1]"));
    }
    // A double real pole split by rounding (by about √ε|λ|) is real on every
    // backend alike (metrics::REAL_AXIS_SQRT_EPS; issue 23: f32 gave ζ =
    // 0.99999994 where f64 gave two reals).
    if let Some(exact) = &t.eigs {
        if t.jordan == 2 && exact.iter().all(|e| e.1 == 0.0) && !zeta.is_nan() {
            fail(format!(
                "min_damping {zeta} for a real spectrum with a double pole: {computed:?}"
            ));
        }
    }
    // Eigenvalues against the exact ones.
    let Some(exact) = &t.eigs else {
        fail("converged on a non-finite matrix".into());
        return bad;
    };
    let k = t.jordan as f64;
    let delta = 16.0 * n as f64 * eps * t.norm * t.kappa;
    let delta = delta + n as f64 * backend.tiny();
    let tol = 4.0 * delta.powf(1.0 / k) * t.norm.max(delta).powf(1.0 - 1.0 / k);
    let mut used = vec![false; n];
    let mut worst: f64 = 0.0;
    for &e in exact {
        let best = computed
            .iter()
            .enumerate()
            .filter(|(j, _)| !used[*j])
            .map(|(j, c)| (j, (c.0 - e.0).hypot(c.1 - e.1)))
            .fold(
                (usize::MAX, f64::INFINITY),
                |a, b| if b.1 < a.1 { b } else { a },
            );
        if best.0 == usize::MAX {
            break;
        }
        used[best.0] = true;
        worst = worst.max(best.1);
    }
    if worst > tol {
        fail(format!(
            "eigenvalues {computed:?} vs exact {exact:?}: error {worst:.3e} > tol {tol:.3e}"
        ));
    }
    let alpha = exact.iter().map(|e| e.0).fold(f64::NEG_INFINITY, f64::max);
    if alpha.abs() > tol && stable != f64::from(u8::from(alpha < 0.0)) {
        fail(format!(
            "classification: stable {stable} but exact abscissa {alpha} (tol {tol:.3e})"
        ));
    }
    // Ride columns.
    if stable == 1.0 && !t.ride_absent && rec[ride.clone()].iter().any(|v| v.is_nan()) {
        fail(format!(
            "stable but NaN ride metric: {:?}",
            &rec[ride.clone()]
        ));
    }
    if t.ride_absent && rec[ride.clone()].iter().any(|v| !v.is_nan()) {
        fail(format!(
            "output rows not finite but ride metrics {:?}",
            &rec[ride]
        ));
    }
    bad
}

/// Every case on `backend`: each record against the truth, and on a GPU
/// backend the ride metrics against the CPU's where the case is well
/// conditioned.
fn pathological_models_on_every_backend(backend: TestBackend) {
    let start = Instant::now();
    let mut failures = Vec::new();
    let mut summary = String::new();
    for case in cases() {
        let layout = RecordLayout::new(case.sys.n_states, case.sys.n_outputs, &case.spec);
        let stride = layout.len();
        let out = evaluate(&case, backend);
        for (i, rec) in out.chunks(stride).enumerate() {
            failures.extend(check(&case, backend, i, rec, &case.truth[i]));
        }
        let flags: Vec<String> = out
            .chunks(stride)
            .map(|r| {
                format!(
                    "c{}s{} α={:.3e}",
                    r[RecordLayout::CONVERGED],
                    r[RecordLayout::STABLE],
                    r[RecordLayout::SPECTRAL_ABSCISSA]
                )
            })
            .collect();
        summary.push_str(&format!(
            "{}: {}[{}]\n",
            case.name,
            backend.name(),
            flags.join("; ")
        ));
        // Ride metrics GPU vs CPU on well-conditioned stable points.
        if case.compare_ride && backend != TestBackend::Cpu {
            let cpu = evaluate(&case, TestBackend::Cpu);
            for (i, (g, c)) in out.chunks(stride).zip(cpu.chunks(stride)).enumerate() {
                if g[RecordLayout::STABLE] != 1.0 || c[RecordLayout::STABLE] != 1.0 {
                    continue;
                }
                let t = &case.truth[i];
                let alpha = c[RecordLayout::SPECTRAL_ABSCISSA].abs();
                let rel = 64.0 * backend.epsilon() * (1.0 + t.norm / alpha);
                let off = layout.rms.unwrap();
                for k in off..off + 2 {
                    let (gv, cv) = (g[k], c[k]);
                    // A PSD beyond f32's range makes ∞ the honest f32
                    // answer for every sum over it (rms included).
                    let peak = c[layout.peak_psd.unwrap()];
                    let overflow = backend.is_f32() && peak > f64::from(f32::MAX);
                    if overflow && gv == f64::INFINITY {
                        continue;
                    }
                    if (gv - cv).abs() > rel * cv.abs() {
                        failures.push(format!(
                            "{} [{}] point {i}: {} gpu {gv} cpu {cv} (rel tol {rel:.2e})",
                            case.name,
                            backend.name(),
                            layout.columns[k]
                        ));
                    }
                }
            }
        }
    }
    eprintln!("{summary}");
    eprintln!("pathological {}: {:?}", backend.name(), start.elapsed());
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
common::backend_tests!(pathological_models_on_every_backend);

/// Malformed inputs are documented errors on every backend, not panics.
fn malformed_inputs_are_errors(backend: TestBackend) {
    let mut sys = system(2, &[-1.0, 0.0, 0.0, -1.0], VarMap::Identity, vec![]);
    sys.nominal[1] = f64::NAN;
    let spec = spec(2, 0);
    let layout = RecordLayout::new(2, 1, &spec);
    let mut out = vec![0.0; layout.len()];
    let points = PointSet::Samples { params: &[0.0] };
    let bad_points = PointSet::Samples {
        params: &[f64::INFINITY],
    };
    let ok_sys = system(2, &[-1.0, 0.0, 0.0, -1.0], VarMap::Identity, vec![]);
    let zero_cap = MetricSpec {
        max_qr_iterations: 0,
        ..spec.clone()
    };
    for (what, sys, spec, points) in [
        ("NaN in the system", &sys, &spec, &points),
        ("infinite parameter", &ok_sys, &spec, &bad_points),
        ("iteration cap 0", &ok_sys, &zero_cap, &points),
    ] {
        let result = backend.evaluate(sys, spec, points, &mut out);
        assert!(
            matches!(result, Err(GpuError::Input(_))),
            "{} {what}: {result:?}",
            backend.name()
        );
    }
}
common::backend_tests!(malformed_inputs_are_errors);
