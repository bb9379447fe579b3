//! No input hangs or does nothing (issue 7, item 6): every numeric field of the
//! vehicle file, one at a time, set to values from ±1e-300 to ±1e300, through
//! every analysis command of the real binary. Each run must end within
//! [`LIMIT`] with exit 0, or 2 (bad input) / 3 (numerical failure) and an
//! `error:` message on stderr — never a panic (101), another code, or a hang
//! (the child is killed and the test fails naming the field, value and command).
//!
//! By default each field gets [`VALUES_PER_FIELD`] of the values (rotating, so
//! every value is used on many fields and every field is covered); set
//! `RIDESWEEP_EXTREME_FULL=1` for the whole matrix.
use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

const VEHICLE: &str = include_str!("../src/vehicle/tracv-1977.toml");
const BIN: &str = env!("CARGO_BIN_EXE_ridesweep");

/// A run longer than this is a hang.
const LIMIT: Duration = Duration::from_secs(20);

const VALUES: [&str; 12] = [
    "1e-300", "1e300", "-1e-30", "1e150", "1e-150", "-1e300", "1e30", "-1e-300", "1e-30", "-1e150",
    "-1e30", "1e156",
];
const VALUES_PER_FIELD: usize = 3;

/// Every numeric field of the built-in vehicle file: (section, key). `key` may
/// be `name[i]` for an array element; inline-table keys are found in their line.
fn fields() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let mut section = String::new();
    for line in VEHICLE.lines() {
        let code = line.split('#').next().unwrap().trim();
        if let Some(s) = code.strip_prefix('[') {
            section = s.trim_end_matches(']').to_string();
            continue;
        }
        let Some((key, value)) = code.split_once('=') else {
            continue;
        };
        let (key, value) = (key.trim(), value.trim());
        if let Some(inner) = value.strip_prefix('{') {
            for kv in inner.trim_end_matches('}').split(',') {
                let k = kv.split('=').next().unwrap().trim();
                out.push((section.clone(), k.to_string()));
            }
        } else if value.starts_with('[') {
            let n = value.split(',').count();
            for i in 0..n {
                out.push((section.clone(), format!("{key}[{i}]")));
            }
        } else if value.parse::<f64>().is_ok() {
            out.push((section.clone(), key.to_string()));
        }
    }
    out
}

/// The vehicle text with one field set to `value`.
fn with_field(section: &str, key: &str, value: &str) -> String {
    let mut lines: Vec<String> = VEHICLE.lines().map(str::to_string).collect();
    let header = lines
        .iter()
        .position(|l| l.starts_with(&format!("[{section}]")))
        .unwrap_or_else(|| panic!("no section [{section}]"));
    let (name, index) = match key.split_once('[') {
        Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
        None => (key, None),
    };
    let pat = format!("{name} = ");
    for line in lines.iter_mut().skip(header + 1) {
        if line.starts_with('[') {
            break;
        }
        let Some(at) = line.match_indices(&pat).map(|(i, _)| i).find(|&i| {
            i == 0
                || !line.as_bytes()[i - 1].is_ascii_alphanumeric() && line.as_bytes()[i - 1] != b'_'
        }) else {
            continue;
        };
        let start = at + pat.len();
        let rest = &line[start..];
        let new = match index {
            None => {
                let end = rest.find([',', ' ', '}', '#']).unwrap_or(rest.len());
                format!("{}{value}{}", &line[..start], &rest[end..])
            }
            Some(i) => {
                let close = rest.find(']').unwrap();
                let mut items: Vec<String> = rest[1..close]
                    .split(',')
                    .map(|s| s.trim().to_string())
                    .collect();
                items[i] = value.to_string();
                format!(
                    "{}[{}]{}",
                    &line[..start],
                    items.join(", "),
                    &rest[close + 1..]
                )
            }
        };
        *line = new;
        return lines.join("\n") + "\n";
    }
    panic!("no key {key} under [{section}]");
}

/// The commands run on each variant (`{out}` is a fresh directory).
fn commands(with_figures: bool) -> Vec<Vec<&'static str>> {
    let mut c: Vec<Vec<&str>> = ["rigid", "passive", "active", "blind"]
        .iter()
        .map(|s| vec!["analyze", "-s", s, "--json", "--history", "--spectrum"])
        .collect();
    c.push(vec!["design", "lqr", "--json"]);
    c.push(vec!["design", "passive", "--max-iters", "30", "--json"]);
    c.push(vec!["margins", "--steps", "40", "--json"]);
    c.push(vec!["margins", "-s", "passive", "--steps", "40", "--json"]);
    c.push(vec!["sensitivity", "--json"]);
    if with_figures {
        c.push(vec!["report", "--out", "{out}"]);
    } else {
        c.push(vec!["report", "--no-figures", "--json"]);
    }
    c
}

struct Outcome {
    code: Option<i32>,
    stderr: String,
    elapsed: Duration,
    timed_out: bool,
}

fn run(args: &[String]) -> Outcome {
    let t0 = Instant::now();
    let mut child = Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let mut stderr = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        stderr.read_to_string(&mut s).ok();
        s
    });
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return Outcome {
                code: status.code(),
                stderr: reader.join().unwrap(),
                elapsed: t0.elapsed(),
                timed_out: false,
            };
        }
        if t0.elapsed() > LIMIT {
            child.kill().ok();
            child.wait().ok();
            return Outcome {
                code: None,
                stderr: reader.join().unwrap_or_default(),
                elapsed: t0.elapsed(),
                timed_out: true,
            };
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

struct Job {
    field: String,
    value: &'static str,
    file: PathBuf,
    out: PathBuf,
    args: Vec<&'static str>,
}

#[test]
fn every_field_at_extreme_values_ends_cleanly_on_every_command() {
    let full = std::env::var_os("RIDESWEEP_EXTREME_FULL").is_some();
    let dir = tempfile::tempdir().unwrap();
    let fields = fields();
    assert!(fields.len() >= 45, "found only {} fields", fields.len());
    let mut jobs = Vec::new();
    for (i, (section, key)) in fields.iter().enumerate() {
        let picks: Vec<&'static str> = if full {
            VALUES.to_vec()
        } else {
            (0..VALUES_PER_FIELD)
                .map(|j| VALUES[(i * VALUES_PER_FIELD + j) % VALUES.len()])
                .collect()
        };
        for (j, value) in picks.into_iter().enumerate() {
            let text = with_field(section, key, value);
            assert_ne!(text, VEHICLE, "{section}.{key} was not changed");
            let file = dir.path().join(format!("v{i}_{j}.toml"));
            std::fs::write(&file, text).unwrap();
            // Figures for the first value of each field; tables only otherwise.
            for (k, args) in commands(j == 0).into_iter().enumerate() {
                jobs.push(Job {
                    field: format!("{section}.{key}"),
                    value,
                    file: file.clone(),
                    out: dir.path().join(format!("out{i}_{j}_{k}")),
                    args,
                });
            }
        }
    }
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let slowest = Mutex::new((Duration::ZERO, String::new()));
    let workers = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
        .clamp(2, 8);
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let mut args: Vec<String> = job
                    .args
                    .iter()
                    .map(|a| {
                        if *a == "{out}" {
                            job.out.display().to_string()
                        } else {
                            a.to_string()
                        }
                    })
                    .collect();
                args.push("--vehicle".into());
                args.push(job.file.display().to_string());
                let o = run(&args);
                let what = format!("{} = {} on `{}`", job.field, job.value, job.args.join(" "));
                {
                    let mut sl = slowest.lock().unwrap();
                    if o.elapsed > sl.0 {
                        *sl = (o.elapsed, what.clone());
                    }
                }
                let bad = if o.timed_out {
                    Some(format!("{what}: still running after {LIMIT:?} (killed)"))
                } else {
                    match o.code {
                        Some(0) => None,
                        Some(2 | 3) if o.stderr.contains("error:") && o.stderr.len() > 20 => None,
                        Some(c @ (2 | 3)) => Some(format!(
                            "{what}: exit {c} without a message: {:?}",
                            o.stderr
                        )),
                        c => Some(format!("{what}: exit {c:?}: {}", o.stderr.trim())),
                    }
                };
                if let Some(b) = bad {
                    failures.lock().unwrap().push(b);
                }
            });
        }
    });
    let (t, what) = slowest.into_inner().unwrap();
    eprintln!(
        "{} runs over {} fields in {:.1} s ({workers} workers); slowest {:.2} s: {what}",
        jobs.len(),
        fields.len(),
        t0.elapsed().as_secs_f64(),
        t.as_secs_f64()
    );
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} runs failed:\n{}",
        failures.len(),
        jobs.len(),
        failures.join("\n")
    );
}

/// The case the issue reports: a finite but huge derivative used to spin
/// forever in nalgebra's balancing.
#[test]
fn huge_derivative_is_a_clear_error_not_a_hang() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("huge.toml");
    std::fs::write(&file, with_field("derivatives", "CL_h", "1e156")).unwrap();
    for args in [
        vec!["analyze", "-s", "rigid"],
        vec!["analyze", "-s", "active"],
        vec!["margins"],
    ] {
        let mut a: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        a.extend(["--vehicle".to_string(), file.display().to_string()]);
        let o = run(&a);
        assert!(!o.timed_out, "{args:?} hung");
        assert!(
            matches!(o.code, Some(2 | 3)),
            "{args:?}: exit {:?}: {}",
            o.code,
            o.stderr
        );
        assert!(
            o.stderr.contains("badly scaled") || o.stderr.contains("1e156"),
            "{args:?}: {}",
            o.stderr
        );
    }
}

#[test]
fn the_field_editor_finds_every_kind_of_field() {
    let t = with_field("active", "gap_te", "7");
    assert!(t.contains("gap_te = 7,"), "{t}");
    let t = with_field("guideway", "filter_time_constants[1]", "9");
    assert!(t.contains("[0.24, 9]"), "{t}");
    let t = with_field("stations", "cg", "0.5");
    assert!(t.contains("\ncg = 0.5") && t.contains("x_cg = 0.40"), "{t}");
}
