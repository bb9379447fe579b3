//! One backend test suite for every backend: a property written once as
//! `fn name(backend: TestBackend)` and named in [`backend_tests!`]`(name)`
//! runs as the tests `name::cpu`, `name::gpu_f32` and `name::gpu_f64` (as
//! cubecl's `testgen_all!` does for its runtimes), instead of a copy per
//! backend or a loop over the backends inside one test.
//!
//! * [`backend_tests!`] stamps out all three; [`gpu_tests!`] only the two GPU
//!   ones, for the CPU twin checks (a GPU backend against the CPU reference:
//!   on the CPU that comparison could not fail); `backend_tests!(on [KIND, …]:
//!   name)` picks the backends by name.
//! * A GPU test without an adapter prints a visible "SKIPPED: no Vulkan
//!   adapter" line (once per binary) and "SKIPPED: BINARY::NAME::KIND" (per
//!   test) and passes, unless `RIDESWEEP_REQUIRE_GPU=1`, when it fails (the
//!   rule of [`super::context`]); `gpu_f64` on an adapter without `SHADER_F64`
//!   prints "SKIPPED: … no SHADER_F64" and passes (as the loops over the
//!   adapter's precisions skipped it before).
//! * [`TestBackend`] opens the backend, evaluates on it ([`TestBackend::evaluate`],
//!   CPU errors as `GpuError::Input`, the variant both backends share), knows
//!   its tolerance scale ([`TestBackend::epsilon`], [`TestBackend::tiny`]) and
//!   its command-line flags ([`TestBackend::cli_args`]).
#![allow(dead_code)] // not every binary uses every helper
use std::sync::{Mutex, MutexGuard};

use ridesweep::eval::cpu::evaluate_cpu;
use ridesweep::eval::gpu::{GpuContext, GpuError, Precision};
use ridesweep::eval::metrics::{MetricSpec, PointSet};
use ridesweep::family::parametric::ParametricSystem;

/// A backend a test runs on: the CPU reference (f64) or the GPU kernels in
/// one precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TestBackend {
    Cpu,
    Gpu(Precision),
}

impl TestBackend {
    pub const GPU_F32: TestBackend = TestBackend::Gpu(Precision::F32);
    pub const GPU_F64: TestBackend = TestBackend::Gpu(Precision::F64);

    /// The backend of a generated test's name: `cpu`, `gpu_f32` or `gpu_f64`.
    pub fn named(kind: &str) -> TestBackend {
        match kind {
            "cpu" => TestBackend::Cpu,
            "gpu_f32" => TestBackend::GPU_F32,
            "gpu_f64" => TestBackend::GPU_F64,
            _ => panic!("no test backend {kind:?} (cpu, gpu_f32, gpu_f64)"),
        }
    }

    /// Whether the backend can run here: the CPU always; a GPU precision when
    /// the binary's context opened (else the skip-or-fail rule of
    /// [`super::context`]) and, for f64, its adapter has `SHADER_F64` (else a
    /// SKIPPED line).
    pub fn open(self) -> bool {
        let TestBackend::Gpu(precision) = self else {
            return true;
        };
        let Some(ctx) = super::context(env!("CARGO_CRATE_NAME")) else {
            return false;
        };
        let ctx = ctx.lock().unwrap_or_else(|e| e.into_inner());
        if precision == Precision::F64 && !ctx.supports_f64() {
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "SKIPPED: adapter {} has no SHADER_F64",
                ctx.adapter_name()
            );
            return false;
        }
        true
    }

    /// "cpu", "gpu-f32" or "gpu-f64", for failure messages.
    pub fn name(self) -> String {
        match self {
            TestBackend::Cpu => "cpu".into(),
            TestBackend::Gpu(p) => format!("gpu-{p}"),
        }
    }

    /// The GPU precision; None for the CPU.
    pub fn precision(self) -> Option<Precision> {
        match self {
            TestBackend::Cpu => None,
            TestBackend::Gpu(p) => Some(p),
        }
    }

    /// The GPU precision of a GPU backend; panics on the CPU.
    pub fn gpu_precision(self) -> Precision {
        self.precision().expect("a GPU backend")
    }

    /// The GPU kernel in f32 (the backend whose tolerances are the loosest).
    pub fn is_f32(self) -> bool {
        self == TestBackend::GPU_F32
    }

    /// Machine epsilon of the arithmetic (the CPU reference is f64): the
    /// scale of every rounding tolerance.
    pub fn epsilon(self) -> f64 {
        self.precision().unwrap_or(Precision::F64).epsilon()
    }

    /// Smallest normal number of the arithmetic: the absolute error floor of
    /// every operation (f32 holds 1e-170 as 0).
    pub fn tiny(self) -> f64 {
        if self.is_f32() {
            f64::from(f32::MIN_POSITIVE)
        } else {
            f64::MIN_POSITIVE
        }
    }

    /// The flags that select this backend on the command line.
    pub fn cli_args(self) -> Vec<&'static str> {
        match self {
            TestBackend::Cpu => vec!["--backend", "cpu"],
            TestBackend::Gpu(p) => vec!["--backend", "gpu", "--precision", p.name()],
        }
    }

    /// The binary's GPU context, locked (for what only the GPU has: chunk and
    /// workgroup sizes, limits); panics on the CPU.
    pub fn gpu(self) -> MutexGuard<'static, GpuContext> {
        assert!(
            self != TestBackend::Cpu,
            "the CPU backend has no GPU context"
        );
        let ctx: &'static Mutex<GpuContext> =
            super::context(env!("CARGO_CRATE_NAME")).expect("GPU backend without a context");
        ctx.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Evaluate `points` of `sys` into `out` on this backend (the GPU context
    /// locked for the call). The CPU's errors come back as `GpuError::Input`:
    /// they are the input checks that both backends share.
    pub fn evaluate(
        self,
        sys: &ParametricSystem,
        spec: &MetricSpec,
        points: &PointSet,
        out: &mut [f64],
    ) -> Result<(), GpuError> {
        match self {
            TestBackend::Cpu => Ok(evaluate_cpu(sys, spec, points, out)?),
            TestBackend::Gpu(p) => self.gpu().evaluate(sys, spec, points, p, out),
        }
    }
}

/// One GPU test of a binary at a time: they share the binary's one context,
/// and a test's time limits (lavapipe compiling a kernel, a hang detector)
/// must not count the time another test holds the device.
static GPU_TESTS: Mutex<()> = Mutex::new(());

/// Run the body of the generated test `test::kind` on the backend its name
/// gives if it opens (see [`TestBackend::open`]), else say SKIPPED. GPU
/// bodies run one at a time ([`GPU_TESTS`]); CPU bodies in parallel.
pub fn run_on(test: &str, kind: &str, body: fn(TestBackend)) {
    let backend = TestBackend::named(kind);
    if backend.open() {
        let _serial = match backend {
            TestBackend::Cpu => None,
            TestBackend::Gpu(_) => Some(GPU_TESTS.lock().unwrap_or_else(|e| e.into_inner())),
        };
        body(backend);
    } else {
        // Straight to the process's stderr, as `super::context` does.
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "SKIPPED: {test}::{kind}");
    }
}

/// `backend_tests!(name, …)`: for each function `fn name(backend:
/// TestBackend)` of the file, a module `name` with the tests `cpu`, `gpu_f32`
/// and `gpu_f64`, each calling it on its backend; `backend_tests!(on [gpu_f64]:
/// name, …)` names the backends. (A function and a module of one name live in
/// different namespaces, and the function stays ordinary code for rustfmt.)
#[allow(unused_macros)] // not every binary stamps out backend tests
macro_rules! backend_tests {
    (on $kinds:tt: $($name:ident),+ $(,)?) => {
        $(
            $crate::common::backend::backend_tests!(@one $kinds $name);
        )+
    };
    (@one [$($kind:ident),+] $name:ident) => {
        mod $name {
            $(
                #[test]
                fn $kind() {
                    $crate::common::backend::run_on(
                        module_path!(),
                        stringify!($kind),
                        super::$name,
                    );
                }
            )+
        }
    };
    ($($name:ident),+ $(,)?) => {
        $crate::common::backend::backend_tests!(on [cpu, gpu_f32, gpu_f64]: $($name),+);
    };
}

/// [`backend_tests!`] on the two GPU backends only: a CPU twin check (the
/// GPU against the CPU reference) has nothing to compare on the CPU.
#[allow(unused_macros)]
macro_rules! gpu_tests {
    ($($name:ident),+ $(,)?) => {
        $crate::common::backend::backend_tests!(on [gpu_f32, gpu_f64]: $($name),+);
    };
}

#[allow(unused_imports)] // not every binary stamps out backend tests
pub(crate) use {backend_tests, gpu_tests};
