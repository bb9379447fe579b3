//! The layering ARCHITECTURE.md states, checked on the source: the generic
//! numerical layer (`analysis`) and the model-file layer (`lti`) know nothing
//! of the TRACV vehicle (`model`), the sweeper or the report; `model` knows no
//! sweeper, GPU or figures; only the binary knows clap.
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Every `use`/path mention of the `forbidden` names in the files under
/// `src/<dir>`, as "file:line: text".
fn mentions(dir: &str, forbidden: &[&str]) -> Vec<String> {
    let mut files = Vec::new();
    rust_files(&Path::new(ROOT).join("src").join(dir), &mut files);
    let mut found = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for (i, line) in text.lines().enumerate() {
            if forbidden.iter().any(|name| line.contains(name)) {
                found.push(format!("{}:{}: {}", f.display(), i + 1, line.trim()));
            }
        }
    }
    found
}

#[test]
fn analysis_and_lti_know_nothing_of_the_vehicle_or_the_sweeper() {
    let above = [
        "crate::vehicle",
        "crate::sweep",
        "crate::robust",
        "crate::study",
        "crate::study::report",
        "crate::figures",
        "crate::design",
        "wgpu",
    ];
    let found = mentions("analysis", &above);
    assert!(
        found.is_empty(),
        "analysis imports above itself:\n{}",
        found.join("\n")
    );
    let found = mentions("lti", &above);
    assert!(
        found.is_empty(),
        "lti imports above itself:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_vehicle_model_knows_no_sweeper_gpu_or_figures() {
    let found = mentions(
        "model",
        &["crate::sweep", "crate::figures", "wgpu", "crate::robust"],
    );
    assert!(found.is_empty(), "model imports:\n{}", found.join("\n"));
}

#[test]
fn only_the_binary_knows_clap() {
    let mut files = Vec::new();
    rust_files(&Path::new(ROOT).join("src"), &mut files);
    let lib: Vec<String> = files
        .iter()
        .filter(|f| !f.starts_with(Path::new(ROOT).join("src/cli")) && !f.ends_with("main.rs"))
        .filter(|f| std::fs::read_to_string(f).unwrap().contains("clap::"))
        .map(|f| f.display().to_string())
        .collect();
    assert!(lib.is_empty(), "clap outside the binary: {lib:?}");
}
