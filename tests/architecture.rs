//! The tidy rules of ARCHITECTURE.md, checked on the source (after
//! rust-analyzer's `xtask/src/tidy.rs`), so that the docs and the code cannot
//! drift apart: the layer order, `error.rs` importing nothing, clap only in the
//! binary, module docs naming only modules and files that exist, each WGSL
//! kernel and its CPU twin naming each other, ARCHITECTURE.md naming every
//! folder of `src/` (and none that is gone), no folder over a quarter of
//! `src/`, and every relative link of the Markdown docs resolving.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn root() -> &'static Path {
    Path::new(ROOT)
}

fn files_with(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            files_with(&p, ext, out);
        } else if p.extension().is_some_and(|x| x == ext) {
            out.push(p);
        }
    }
}

fn rust_files(dir: &str) -> Vec<PathBuf> {
    let mut v = Vec::new();
    files_with(&root().join(dir), "rs", &mut v);
    v
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn rel(p: &Path) -> String {
    p.strip_prefix(root()).unwrap().display().to_string()
}

/// The top-level folder (layer) of a library file: `src/eval/gpu/shader.rs` →
/// `eval`, `src/error.rs` → `error`; `None` for `lib.rs`, `main.rs` and `cli/`.
fn layer_of(p: &Path) -> Option<String> {
    let r = p.strip_prefix(root().join("src")).unwrap();
    let first = r.components().next()?.as_os_str().to_str()?.to_string();
    match first.as_str() {
        "lib.rs" | "main.rs" => None,
        f => Some(f.trim_end_matches(".rs").to_string()),
    }
}

/// The layer order that ARCHITECTURE.md states, on the line after its
/// `layer order` marker: `` `a` → `b` → … ``.
fn stated_layer_order() -> Vec<String> {
    let text = read(&root().join("ARCHITECTURE.md"));
    let mut lines = text.lines();
    lines
        .find(|l| l.contains("<!-- layer order"))
        .expect("ARCHITECTURE.md has no `<!-- layer order` marker");
    let line = lines.next().expect("no line after the layer-order marker");
    let order: Vec<String> = line
        .split('→')
        .map(|s| s.trim().trim_matches('`').to_string())
        .collect();
    assert!(order.len() > 5, "cannot read the layer order from {line:?}");
    order
}

/// The layers that `crate::` paths name in the code lines (not comments) of `text`.
fn crate_mentions(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(k) = rest.find("crate::") {
            let after = &rest[k + "crate::".len()..];
            let name: String = after
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect();
            out.push((i + 1, name));
            rest = after;
        }
    }
    out
}

#[test]
fn no_layer_imports_a_layer_above_it() {
    let order = stated_layer_order();
    let rank = |l: &str| order.iter().position(|x| x == l);
    let mut found = Vec::new();
    for f in rust_files("src") {
        let Some(layer) = layer_of(&f) else { continue };
        if layer == "cli" {
            continue; // the binary's, above everything
        }
        let me = rank(&layer).unwrap_or_else(|| {
            panic!(
                "{}: layer `{layer}` is not in ARCHITECTURE.md's order",
                rel(&f)
            )
        });
        for (line, name) in crate_mentions(&read(&f)) {
            match rank(&name) {
                Some(r) if r > me => found.push(format!("{}:{line}: {layer} uses {name}", rel(&f))),
                Some(_) => {}
                None => found.push(format!("{}:{line}: `crate::{name}` is no layer", rel(&f))),
            }
        }
    }
    assert!(
        found.is_empty(),
        "imports against the layer order:\n{}",
        found.join("\n")
    );
}

#[test]
fn every_folder_of_src_is_a_stated_layer() {
    let order = stated_layer_order();
    for e in std::fs::read_dir(root().join("src")).unwrap() {
        let p = e.unwrap().path();
        let name = p.file_stem().unwrap().to_str().unwrap().to_string();
        if p.is_dir() || name == "error" {
            assert!(
                order.contains(&name),
                "src/{name} is not in ARCHITECTURE.md's layer order"
            );
        }
    }
}

#[test]
fn error_rs_imports_nothing_from_the_crate() {
    let text = read(&root().join("src/error.rs"));
    let found = crate_mentions(&text);
    assert!(found.is_empty(), "src/error.rs mentions {found:?}");
}

#[test]
fn only_the_binary_knows_clap() {
    let lib: Vec<String> = rust_files("src")
        .iter()
        .filter(|f| !f.starts_with(root().join("src/cli")) && !f.ends_with("main.rs"))
        .filter(|f| read(f).contains("clap::"))
        .map(|f| rel(f))
        .collect();
    assert!(lib.is_empty(), "clap outside the binary: {lib:?}");
}

/// The file of module `path` (segments after `crate::`), if it exists.
fn module_file(path: &[&str]) -> Option<PathBuf> {
    let mut dir = root().join("src");
    for (i, seg) in path.iter().enumerate() {
        let file = dir.join(format!("{seg}.rs"));
        let modrs = dir.join(seg).join("mod.rs");
        let last = i + 1 == path.len();
        if last {
            return [file, modrs].into_iter().find(|p| p.exists());
        }
        if !dir.join(seg).is_dir() {
            return None;
        }
        dir = dir.join(seg);
    }
    None
}

/// Whether a `crate::` path names something that exists: every lower-case
/// segment followed by more segments is a module, and a last lower-case
/// segment that is no module is a word of its module's file.
fn crate_path_exists(path: &str) -> Result<(), String> {
    let segs: Vec<&str> = path.split("::").filter(|s| !s.is_empty()).collect();
    let mut module: Vec<&str> = Vec::new();
    let mut file = root().join("src/lib.rs");
    for (i, seg) in segs.iter().enumerate() {
        let upper = seg.starts_with(|c: char| c.is_ascii_uppercase());
        if upper {
            return Ok(()); // a type, a trait or a constant: rustdoc checks items
        }
        let mut candidate = module.clone();
        candidate.push(seg);
        if let Some(f) = module_file(&candidate) {
            module = candidate;
            file = f;
            continue;
        }
        if i + 1 < segs.len() {
            return Err(format!(
                "`{seg}` is no module of crate::{}",
                module.join("::")
            ));
        }
        let text = read(&file);
        let word = |t: &str| {
            t.match_indices(seg).any(|(k, _)| {
                let before = t[..k]
                    .chars()
                    .last()
                    .is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
                let after = t[k + seg.len()..]
                    .chars()
                    .next()
                    .is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
                before && after
            })
        };
        if !word(&text) {
            return Err(format!("`{seg}` is not in {}", rel(&file)));
        }
    }
    Ok(())
}

/// Repository paths (`src/…`, `shaders/…`, `tests/…`, `sweeps/…`, `docs/…`)
/// named in `text`.
fn repo_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for prefix in ["src/", "shaders/", "tests/", "sweeps/", "docs/"] {
        for (k, _) in text.match_indices(prefix) {
            let before = text[..k].chars().last();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '/' || c == '_' || c == '.') {
                continue;
            }
            let p: String = text[k..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || matches!(c, '/' | '_' | '-' | '.' | '*'))
                .collect();
            let p = p.trim_end_matches('.').to_string();
            let placeholder = p
                .split(|c: char| !c.is_ascii_alphabetic())
                .any(|w| w.len() >= 3 && w.chars().all(|c| c.is_ascii_uppercase()));
            if p.contains('*') || placeholder || p.ends_with('/') && p.matches('/').count() == 1 {
                continue; // a pattern (`sweeps/*.toml`, `sweeps/NAME.toml`), or the folder itself
            }
            out.push(p);
        }
    }
    out
}

#[test]
fn module_docs_name_only_modules_and_files_that_exist() {
    let mut files = rust_files("src");
    files.extend(rust_files("tests"));
    let layers = stated_layer_order();
    let mut found = Vec::new();
    for f in &files {
        for (i, line) in read(f).lines().enumerate() {
            let t = line.trim_start();
            if !(t.starts_with("//!") || t.starts_with("///") || t.starts_with("//")) {
                continue;
            }
            let mut rest = t;
            while let Some(k) = rest.find("crate::") {
                let after = &rest[k + "crate::".len()..];
                let path: String = after
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':')
                    .collect();
                if let Err(e) = crate_path_exists(path.trim_end_matches(':')) {
                    found.push(format!("{}:{}: crate::{path}: {e}", rel(f), i + 1));
                }
                rest = after;
            }
            // `layer::module::item` in backticks, without `crate::`.
            for (k, _) in t.match_indices('`') {
                let after = &t[k + 1..];
                let path: String = after
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == ':')
                    .collect();
                let first = path.split("::").next().unwrap_or("");
                if path.contains("::") && layers.iter().any(|l| l == first) {
                    if let Err(e) = crate_path_exists(path.trim_end_matches(':')) {
                        found.push(format!("{}:{}: `{path}`: {e}", rel(f), i + 1));
                    }
                }
            }
            for (k, _) in t.match_indices("(mod@") {
                let name: String = t[k + 5..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                let dir = if f.ends_with("mod.rs") || f.ends_with("lib.rs") {
                    f.parent().unwrap().to_path_buf()
                } else {
                    f.with_extension("")
                };
                if !dir.join(format!("{name}.rs")).exists()
                    && !dir.join(&name).join("mod.rs").exists()
                {
                    found.push(format!(
                        "{}:{}: links module `{name}`, which does not exist",
                        rel(f),
                        i + 1
                    ));
                }
            }
            for p in repo_paths(t) {
                if !root().join(&p).exists() {
                    found.push(format!("{}:{}: `{p}` does not exist", rel(f), i + 1));
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "stale names in comments:\n{}",
        found.join("\n")
    );
}

#[test]
fn every_wgsl_kernel_and_its_cpu_twin_name_each_other() {
    let mut wgsl = Vec::new();
    files_with(&root().join("shaders"), "wgsl", &mut wgsl);
    assert!(!wgsl.is_empty());
    let mut found = Vec::new();
    for w in &wgsl {
        let text = read(w);
        let name = format!("shaders/{}", w.file_name().unwrap().to_str().unwrap());
        let header: Vec<&str> = text.lines().take_while(|l| l.starts_with("//")).collect();
        let Some(line) = header.iter().find(|l| l.contains("CPU twin:")) else {
            found.push(format!("{name}: no `// CPU twin:` line in its header"));
            continue;
        };
        let twins = repo_paths(line);
        if twins.is_empty() {
            found.push(format!("{name}: `CPU twin:` names no file"));
        }
        for t in twins {
            let p = root().join(&t);
            if !p.exists() {
                found.push(format!("{name}: its twin {t} does not exist"));
                continue;
            }
            let doc: String = read(&p)
                .lines()
                .take_while(|l| l.starts_with("//!") || l.trim().is_empty())
                .collect::<Vec<_>>()
                .join("\n");
            if !doc.contains(&name) {
                found.push(format!("{t}: its `//!` header does not name {name}"));
            }
        }
    }
    assert!(found.is_empty(), "kernels and twins:\n{}", found.join("\n"));
}

#[test]
fn architecture_md_names_every_folder_and_only_existing_ones() {
    let text = read(&root().join("ARCHITECTURE.md"));
    let mut found = Vec::new();
    // Every folder of src/, at any depth, is named: a top-level one by a
    // heading, a nested one as `parent/child/` or `child/` in the text.
    fn dirs(d: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.push(p.clone());
                dirs(&p, out);
            }
        }
    }
    let mut all = Vec::new();
    dirs(&root().join("src"), &mut all);
    for d in all {
        let r = d.strip_prefix(root().join("src")).unwrap();
        let name = r.display().to_string();
        if r.components().count() == 1 {
            if !text.contains(&format!("### `src/{name}/`")) {
                found.push(format!("no heading for src/{name}/"));
            }
        } else {
            let leaf = d.file_name().unwrap().to_str().unwrap();
            if !text.contains(&format!("`{leaf}/`")) && !text.contains(&format!("{name}/")) {
                found.push(format!("src/{name}/ is not named"));
            }
        }
    }
    for p in repo_paths(&text) {
        if !root().join(&p).exists() {
            found.push(format!("names {p}, which does not exist"));
        }
    }
    for line in text.lines().filter(|l| l.starts_with("### `src/")) {
        let p = line.trim_start_matches("### `").trim_end_matches('`');
        if !root().join(p).exists() {
            found.push(format!("a heading for {p}, which does not exist"));
        }
    }
    assert!(
        found.is_empty(),
        "ARCHITECTURE.md and the tree:\n{}",
        found.join("\n")
    );
}

#[test]
fn no_folder_holds_over_a_quarter_of_src() {
    let mut lines: BTreeMap<String, usize> = BTreeMap::new();
    let mut total = 0;
    for f in rust_files("src") {
        let n = read(&f).lines().count();
        total += n;
        let r = f.strip_prefix(root().join("src")).unwrap();
        if r.components().count() > 1 {
            let top = r.components().next().unwrap().as_os_str().to_str().unwrap();
            *lines.entry(top.to_string()).or_default() += n;
        }
    }
    let over: Vec<String> = lines
        .iter()
        .filter(|(_, &n)| 4 * n > total)
        .map(|(d, n)| format!("src/{d}/: {n} of {total} lines"))
        .collect();
    assert!(over.is_empty(), "folders over a quarter of src/: {over:?}");
}

#[test]
fn relative_links_of_the_markdown_docs_resolve() {
    let mut docs = vec![
        root().join("README.md"),
        root().join("CHANGELOG.md"),
        root().join("ARCHITECTURE.md"),
    ];
    files_with(&root().join("docs"), "md", &mut docs);
    let mut found = Vec::new();
    for d in &docs {
        let text = read(d);
        for (k, _) in text.match_indices("](") {
            let target: String = text[k + 2..].chars().take_while(|&c| c != ')').collect();
            if target.starts_with("http")
                || target.starts_with('#')
                || target.starts_with("mailto:")
            {
                continue;
            }
            let file = target.split('#').next().unwrap();
            let p = d.parent().unwrap().join(file);
            if !p.exists() {
                found.push(format!("{}: link to {target}", rel(d)));
            }
        }
    }
    assert!(found.is_empty(), "broken links:\n{}", found.join("\n"));
}
