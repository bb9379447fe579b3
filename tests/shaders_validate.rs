//! Every `shaders/*.wgsl` parses and validates with naga, in both precisions
//! and at several sizes, exactly as the GPU backend assembles it (includes
//! expanded from the files on disk, marker lines specialised).
//!
//! This test exists so that a shader error shows up in plain `cargo test` on a
//! machine without any GPU, and so that a kernel that is never compiled cannot
//! rot. It fails if no shader is found: a test that finds nothing and passes
//! would be a defect.
use ridesweep::eval::gpu::shader::{embedded, expand_includes, specialize, Kernel, Specialization};
use ridesweep::eval::gpu::Precision;
use std::path::PathBuf;

fn shader_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders")
}

fn shader_files() -> Vec<(String, String)> {
    let mut files: Vec<(String, String)> = std::fs::read_dir(shader_dir())
        .expect("shaders/ directory is missing")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "wgsl"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&p).expect("unreadable shader");
            (name, text)
        })
        .collect();
    files.sort();
    files
}

fn validate(name: &str, src: &str) -> Result<naga::Module, String> {
    let module = naga::front::wgsl::parse_str(src)
        .map_err(|e| format!("{name}: parse error:\n{}", e.emit_to_string(src)))?;
    let mut validator = naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    );
    validator
        .validate(&module)
        .map_err(|e| format!("{name}: validation error:\n{}", e.emit_to_string(src)))?;
    Ok(module)
}

#[test]
fn every_shader_validates_in_both_precisions() {
    let files = shader_files();
    assert!(
        !files.is_empty(),
        "no .wgsl file found under {}",
        shader_dir().display()
    );
    let resolve = |name: &str| std::fs::read_to_string(shader_dir().join(name)).ok();
    // A file another file includes is validated as part of it (it needs the
    // constants the includer's first include defines).
    let included: Vec<String> = files
        .iter()
        .flat_map(|(_, text)| {
            text.lines()
                .filter_map(|l| l.trim().strip_prefix("//#include"))
                .map(|n| n.trim().to_owned())
                .collect::<Vec<_>>()
        })
        .collect();
    let mut checked = 0;
    let mut failures = Vec::new();
    for (name, text) in files.iter().filter(|(n, _)| !included.contains(n)) {
        let expanded = match expand_includes(text, &resolve) {
            Ok(s) => s,
            Err(e) => {
                failures.push(format!("{name}: {e}"));
                continue;
            }
        };
        for precision in [Precision::F32, Precision::F64] {
            for (n, m, na) in [(1, 1, 1), (4, 2, 1), (6, 4, 2), (8, 8, 8), (12, 8, 8)] {
                let spec = Specialization {
                    precision,
                    n_states: n,
                    n_outputs: m,
                    n_accel: na,
                    workgroup_size: 64,
                    program_math: n != 4, // both forms of the interpreter
                };
                let label = format!("{name} ({precision}, N={n}, M={m}, NA={na})");
                match specialize(&expanded, &spec).and_then(|s| validate(&label, &s)) {
                    Ok(_) => checked += 1,
                    Err(e) => failures.push(e),
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
    assert!(checked > 0, "no shader variant was validated");
}

#[test]
fn kernels_have_an_entry_point_and_match_the_embedded_copy() {
    let files = shader_files();
    for kernel in [Kernel::ClosedLoopEigen, Kernel::FrequencyResponse] {
        let (_, on_disk) = files
            .iter()
            .find(|(n, _)| n == kernel.file_name())
            .unwrap_or_else(|| panic!("{} missing from shaders/", kernel.file_name()));
        assert_eq!(Some(on_disk.as_str()), embedded(kernel.file_name()));
        let spec = Specialization {
            precision: Precision::F32,
            n_states: 6,
            n_outputs: 4,
            n_accel: 2,
            workgroup_size: 64,
            program_math: true,
        };
        let src = ridesweep::eval::gpu::shader::kernel_source(kernel, &spec).unwrap();
        let module = validate(kernel.file_name(), &src).unwrap();
        assert!(
            module.entry_points.iter().any(|e| e.name == "main"),
            "{} has no `main` entry point",
            kernel.file_name()
        );
    }
    // Every file on disk is embedded (a new shader must be registered).
    for (name, _) in &files {
        assert!(embedded(name).is_some(), "{name} is not in shader::SOURCES");
    }
}

#[test]
fn a_broken_shader_is_caught() {
    // The harness itself must be able to fail.
    let spec = Specialization {
        precision: Precision::F64,
        n_states: 4,
        n_outputs: 1,
        n_accel: 1,
        workgroup_size: 64,
        program_math: true,
    };
    let src = specialize(embedded("parametric_system.wgsl").unwrap(), &spec).unwrap();
    assert!(validate("lib", &src).is_ok());
    let broken = src.replace("return dsc;", "return 1u;");
    assert!(validate("broken", &broken).is_err());
    assert!(
        specialize("alias REAL = f32;", &spec).is_err(),
        "missing markers must be refused"
    );
}
