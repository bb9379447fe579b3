//! The WGSL sources of the sweep kernels and how a pipeline's source is made
//! from them.
//!
//! This file exists because one WGSL text serves every precision and size:
//! `shaders/*.wgsl` are written for f32 and 8 states, and [`specialize`] replaces
//! a handful of marker lines (`alias REAL = f32;`, `const N: u32 = 8u;`, …) before
//! a pipeline is built. Sizes are compile-time constants so that the driver
//! unrolls every loop over states and keeps matrices in registers. WGSL has no
//! include, so kernels share code through a line `//#include <file>` that
//! [`expand_includes`] replaces by the named file (one level, no cycles).
//! Loops marked `//#unroll` are unrolled here ([`unroll_loops`]), because the
//! drivers will not unroll them and a matrix indexed by a loop variable cannot
//! stay in registers. `tests/shaders_validate.rs` runs the same steps on the
//! files on disk.
//!
//! For shader development, `RIDESWEEP_SHADER_DIR=<dir>` makes
//! [`kernel_source`] read the kernels from `<dir>` instead of the embedded
//! copies (no rebuild per edit; `tests/gpu_vs_cpu.rs` then checks the edit).
use crate::eval::gpu::Precision;

/// A compute kernel of the GPU backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// `shaders/closed_loop_eigen.wgsl`: stability metrics and eigenvalues.
    ClosedLoopEigen,
    /// `shaders/frequency_response.wgsl`: ride metrics.
    FrequencyResponse,
    /// `shaders/subbox_vertices.wgsl`: certify's vertex checks (f64 only).
    SubboxVertices,
}

impl Kernel {
    /// File name under `shaders/`.
    pub fn file_name(self) -> &'static str {
        match self {
            Kernel::ClosedLoopEigen => "closed_loop_eigen.wgsl",
            Kernel::FrequencyResponse => "frequency_response.wgsl",
            Kernel::SubboxVertices => "subbox_vertices.wgsl",
        }
    }

    /// Unexpanded source, as embedded at build time.
    pub fn source(self) -> &'static str {
        embedded(self.file_name()).unwrap_or("")
    }
}

/// Every `shaders/*.wgsl` file, embedded at build time: (file name, text).
pub const SOURCES: &[(&str, &str)] = &[
    (
        "parametric_system.wgsl",
        include_str!("../../../shaders/parametric_system.wgsl"),
    ),
    (
        "francis_qr.wgsl",
        include_str!("../../../shaders/francis_qr.wgsl"),
    ),
    (
        "modal_form.wgsl",
        include_str!("../../../shaders/modal_form.wgsl"),
    ),
    (
        "closed_loop_eigen.wgsl",
        include_str!("../../../shaders/closed_loop_eigen.wgsl"),
    ),
    (
        "frequency_response.wgsl",
        include_str!("../../../shaders/frequency_response.wgsl"),
    ),
    (
        "subbox_vertices.wgsl",
        include_str!("../../../shaders/subbox_vertices.wgsl"),
    ),
];

/// The embedded text of `shaders/<name>`.
pub fn embedded(name: &str) -> Option<&'static str> {
    SOURCES.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// Compile-time constants substituted into a kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Specialization {
    pub precision: Precision,
    /// N, 1..=12 (`parametric::MAX_STATES`).
    pub n_states: u32,
    /// M ≥ 1 (array sizes cannot be 0: a system without outputs uses 1).
    pub n_outputs: u32,
    /// NA ≥ 1 (as M).
    pub n_accel: u32,
    /// Invocations per workgroup.
    pub workgroup_size: u32,
    /// Whether the expression programs use exp, ln, sin, cos or powers
    /// (false compiles the interpreter without them: their code costs time
    /// on CPU drivers even where no program takes it).
    pub program_math: bool,
}

/// Marker lines as written in `shaders/parametric_system.wgsl`.
const MARK_REAL: &str = "alias REAL = f32;";
const MARK_N: &str = "const N: u32 = 8u;";
const MARK_M: &str = "const M: u32 = 8u;";
const MARK_NA: &str = "const NA: u32 = 8u;";
const MARK_EPS: &str = "const EPS: REAL = REAL(1.1920928955078125e-7);";
const MARK_WG: &str = "const WG: u32 = 64u;";
const MARK_HUGE: &str = "const HUGE: REAL = REAL(3.0e38);";
/// Optional (at most once): kernels without expression programs omit it.
const MARK_PROGRAM_MATH: &str = "const PROGRAM_MATH: bool = true;";

/// Replace every line `//#include <file>` by `resolve(file)`. Included files may
/// not include further files.
pub fn expand_includes(
    src: &str,
    resolve: &dyn Fn(&str) -> Option<String>,
) -> Result<String, String> {
    let mut out = String::with_capacity(src.len() * 2);
    for line in src.lines() {
        if let Some(name) = line.trim().strip_prefix("//#include") {
            let name = name.trim();
            let text = resolve(name).ok_or_else(|| format!("included file {name} not found"))?;
            if text.lines().any(|l| l.trim().starts_with("//#include")) {
                return Err(format!("{name} includes another file; one level only"));
            }
            out.push_str(&text);
        } else {
            out.push_str(line);
        }
        out.push('\n');
    }
    Ok(out)
}

/// Unroll every loop marked by a line `//#unroll` immediately above it. The
/// loop must read `for (var <v> = <a>u; <v> < <B>; <v>++) {` with `a` an integer
/// and `B` one of `N`, `M`, `NA` or an integer; it becomes the blocks
/// `{ let <v>: u32 = <c>u; <body> }` for c = a..B, in order. Nested marked loops
/// are unrolled too. The body must not `break` or `continue` the marked loop.
///
/// Why: drivers unroll only small loops (Mesa's NIR does not unroll a loop
/// whose body holds other loops worth more than ~800 instructions); a loop
/// that stays a loop turns every `h[k][j]` into a per-lane gather from scratch
/// memory, which made llvmpipe 5–10× slower. With constant indices the
/// matrices live in registers.
pub fn unroll_loops(src: &str, spec: &Specialization) -> Result<String, String> {
    let lines: Vec<&str> = src.lines().collect();
    let mut out = String::with_capacity(src.len() * 4);
    let mut i = 0;
    while i < lines.len() {
        if lines[i].trim() != "//#unroll" {
            out.push_str(lines[i]);
            out.push('\n');
            i += 1;
            continue;
        }
        let header = lines
            .get(i + 1)
            .ok_or("//#unroll at the end of the file")?
            .trim();
        let (var, first, bound) = parse_counted_for(header, spec).ok_or_else(|| {
            format!("//#unroll must precede `for (var v = 0u; v < N; v++) {{`, found `{header}`")
        })?;
        // Body: from the line after the header to the line closing its brace.
        let mut depth = 1i32;
        let mut end = None;
        for (k, line) in lines.iter().enumerate().skip(i + 2) {
            let code = line.split("//").next().unwrap_or("");
            depth += code.matches('{').count() as i32 - code.matches('}').count() as i32;
            if depth == 0 {
                end = Some(k);
                break;
            }
        }
        let end = end.ok_or_else(|| format!("unbalanced braces after `{header}`"))?;
        let closing = lines[end].trim();
        if closing != "}" {
            return Err(format!(
                "the loop `{header}` must end with a line holding only `}}`"
            ));
        }
        let body = lines[i + 2..end].join("\n");
        let body = unroll_loops(&body, spec)?;
        for c in first..bound {
            out.push_str(&format!("{{ let {var}: u32 = {c}u;\n"));
            out.push_str(&body);
            out.push_str("}\n");
        }
        i = end + 1;
    }
    Ok(out)
}

/// `for (var v = A u; v < B; v++) {` → (v, A, B) with B resolved.
fn parse_counted_for(header: &str, spec: &Specialization) -> Option<(String, u32, u32)> {
    let inner = header.strip_prefix("for (var ")?.strip_suffix(") {")?;
    let mut parts = inner.split(';').map(str::trim);
    let (var, init) = parts.next()?.split_once('=')?;
    let var = var.trim();
    let first: u32 = init.trim().strip_suffix('u')?.parse().ok()?;
    let (v2, bound) = parts.next()?.split_once('<')?;
    let step = parts.next()?;
    if v2.trim() != var || step != format!("{var}++") || parts.next().is_some() {
        return None;
    }
    let bound = match bound.trim() {
        "N" => spec.n_states,
        "M" => spec.n_outputs,
        "NA" => spec.n_accel,
        b => b.strip_suffix('u').unwrap_or(b).parse().ok()?,
    };
    Some((var.to_string(), first, bound))
}

/// Substitute precision, sizes and workgroup size into an expanded source,
/// then unroll the marked loops ([`unroll_loops`]). Each marker line must
/// occur exactly once.
pub fn specialize(src: &str, spec: &Specialization) -> Result<String, String> {
    // HUGE: entries beyond it make a point "not converged" (f32: its range;
    // f64: the CPU backend's 1e150, whose squares still fit).
    let (real, eps, huge) = match spec.precision {
        Precision::F32 => ("f32", "1.1920928955078125e-7", "3.0e38"),
        Precision::F64 => ("f64", "2.220446049250313e-16", "1.0e150"),
    };
    let replacements = [
        (MARK_REAL, format!("alias REAL = {real};")),
        (MARK_N, format!("const N: u32 = {}u;", spec.n_states)),
        (MARK_M, format!("const M: u32 = {}u;", spec.n_outputs)),
        (MARK_NA, format!("const NA: u32 = {}u;", spec.n_accel)),
        (MARK_EPS, format!("const EPS: REAL = REAL({eps});")),
        (
            MARK_WG,
            format!("const WG: u32 = {}u;", spec.workgroup_size),
        ),
        (MARK_HUGE, format!("const HUGE: REAL = REAL({huge});")),
    ];
    let mut found = [0usize; 7];
    let mut math_lines = 0;
    let mut out = String::with_capacity(src.len());
    for line in src.lines() {
        let trimmed = line.trim();
        if trimmed == MARK_PROGRAM_MATH {
            math_lines += 1;
            out.push_str(&format!(
                "const PROGRAM_MATH: bool = {};\n",
                spec.program_math
            ));
            continue;
        }
        match replacements.iter().position(|(m, _)| *m == trimmed) {
            Some(k) => {
                found[k] += 1;
                out.push_str(&replacements[k].1);
            }
            None => out.push_str(line),
        }
        out.push('\n');
    }
    if math_lines > 1 {
        return Err(format!(
            "marker line `{MARK_PROGRAM_MATH}` found {math_lines} times"
        ));
    }
    if let Some(k) = found.iter().position(|&c| c != 1) {
        return Err(format!(
            "marker line `{}` found {} times, expected once",
            replacements[k].0, found[k]
        ));
    }
    unroll_loops(&out, spec)
}

/// The ready-to-compile source of `kernel` from the embedded files.
pub fn kernel_source(kernel: Kernel, spec: &Specialization) -> Result<String, String> {
    if let Ok(dir) = std::env::var("RIDESWEEP_SHADER_DIR") {
        let dir = std::path::PathBuf::from(dir);
        let read = |name: &str| std::fs::read_to_string(dir.join(name)).ok();
        let src = read(kernel.file_name()).ok_or("kernel not in RIDESWEEP_SHADER_DIR")?;
        return specialize(&expand_includes(&src, &read)?, spec);
    }
    let expanded = expand_includes(kernel.source(), &|name| embedded(name).map(str::to_owned))?;
    specialize(&expanded, spec)
}
