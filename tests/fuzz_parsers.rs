//! Property test of the two file parsers on hostile input: the shipped vehicle
//! and sweep files, mutated by a seeded RNG (lines deleted, duplicated or
//! swapped, characters flipped, numbers replaced by nan/inf/-1/1e308/huge
//! integers/strings, random bytes, truncation), must give a `Vehicle`/`Plan` or
//! an error with a message — never a panic. Plans that parse also go through
//! the steps a sweep takes next (metric specification, parametric expansion),
//! which must not panic either.
//!
//! Bounded and deterministic: `RIDESWEEP_FUZZ_CASES` (default 3000) cases from
//! `RIDESWEEP_FUZZ_SEED` (default 1977). A failure prints the input.
use std::panic::{catch_unwind, AssertUnwindSafe};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use ridesweep::sweep::plan::{Plan, Points};
use ridesweep::sweep::run::{check_distribution, draw_samples};
use ridesweep::sweep::spec::try_metric_spec;
use ridesweep::vehicle::file::Vehicle;

const VEHICLE: &str = include_str!("../src/vehicle/tracv-1977.toml");
/// Every key a sweep file may have, so that mutations reach every check.
const EVERY_KEY_GRID: &str = r#"
title = "every key"
vehicle = "builtin"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.5, 1.5]
steps = 4
spacing = "linear"
[[axis]]
param = "derivatives.CL_h"
value = [20.0, 40.0]
steps = 3
spacing = "log"
[design]
gains = [[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]]
[metrics]
ride = true
eigenvalues = true
stations = ["cg", "rear", 0.25, 1]
f_min_hz = 0.1
f_max_hz = 40.0
boundary = "reduced-comfort"
exposure = "1h"
max_qr_iterations = 200
[output]
format = "both"
"#;
const EVERY_KEY_SAMPLES: &str = r#"
suspension = "passive"
[samples]
count = 100
seed = 3
[[samples.param]]
param = "passive.K1_ftlb_per_rad"
normal = 0.2
[[samples.param]]
param = "passive.B1_ftlbs_per_rad"
uniform = [0.5, 2.0]
[design]
K1_ftlb_per_rad = 1.0e6
K2_ftlb_per_rad = 2.0e6
B1_ftlbs_per_rad = 1.0e5
B2_ftlbs_per_rad = 2.0e5
[metrics]
ride = true
f_max_hz = 20.0
[output]
format = "npy"
"#;
const SWEEPS: [&str; 6] = [
    EVERY_KEY_GRID,
    EVERY_KEY_SAMPLES,
    include_str!("../sweeps/active-critical-gains.toml"),
    include_str!("../sweeps/active-derivative-uncertainty.toml"),
    include_str!("../sweeps/active-monte-carlo.toml"),
    include_str!("../sweeps/passive-spring-damper.toml"),
];

const REPLACEMENTS: [&str; 24] = [
    "nan",
    "-nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "-0.0",
    "1",
    "2",
    "1e308",
    "-1e308",
    "1e-320",
    "99999999999999999999999",
    "9223372036854775807",
    "-9223372036854775808",
    "4294967296",
    "1000000000",
    "\"text\"",
    "\"\"",
    "[]",
    "[1, 2, 3]",
    "{}",
    "true",
    "0x7fffffff",
];

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Byte ranges of the number-like tokens of `text`.
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts =
            b[i].is_ascii_digit() || (b[i] == b'-' && b.get(i + 1).is_some_and(u8::is_ascii_digit));
        if starts && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')) {
            let s = i;
            i += 1;
            while i < b.len()
                && (b[i].is_ascii_alphanumeric() || matches!(b[i], b'.' | b'-' | b'+' | b'_'))
            {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

fn floor_char(text: &str, mut i: usize) -> usize {
    i = i.min(text.len());
    while !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// One random mutation of `text`.
fn mutate(text: &str, rng: &mut ChaCha8Rng, donors: &[&str]) -> String {
    let lines: Vec<&str> = text.lines().collect();
    let pick = |rng: &mut ChaCha8Rng, n: usize| rng.random_range(0..n.max(1));
    match rng.random_range(0..9) {
        0 if !lines.is_empty() => {
            let k = pick(rng, lines.len());
            let mut v = lines.clone();
            v.remove(k);
            v.join("\n")
        }
        1 if !lines.is_empty() => {
            let k = pick(rng, lines.len());
            let mut v = lines.clone();
            v.insert(k, lines[k]);
            v.join("\n")
        }
        2 if lines.len() > 1 => {
            let (a, b) = (pick(rng, lines.len()), pick(rng, lines.len()));
            let mut v = lines.clone();
            v.swap(a, b);
            v.join("\n")
        }
        3 | 4 => {
            let nums = numbers(text);
            if nums.is_empty() {
                return text.to_string();
            }
            let (s, e) = nums[pick(rng, nums.len())];
            let r = REPLACEMENTS[pick(rng, REPLACEMENTS.len())];
            format!("{}{r}{}", &text[..s], &text[e..])
        }
        5 if !text.is_empty() => {
            // Flip one character to a random printable one (or a TOML metacharacter).
            let at = floor_char(text, pick(rng, text.len()));
            let c = if rng.random_bool(0.5) {
                char::from(rng.random_range(0x20u8..0x7f))
            } else {
                [
                    '"', '=', '[', ']', '#', '\n', '.', ',', '\'', '{', '}', 'é', '\u{0}',
                ][pick(rng, 13)]
            };
            let len = text[at..].chars().next().map_or(0, char::len_utf8);
            format!("{}{c}{}", &text[..at], &text[at + len..])
        }
        6 => {
            // Random bytes (made UTF-8) at a random place.
            let at = floor_char(text, pick(rng, text.len() + 1));
            let bytes: Vec<u8> = (0..rng.random_range(1..24)).map(|_| rng.random()).collect();
            format!(
                "{}{}{}",
                &text[..at],
                String::from_utf8_lossy(&bytes),
                &text[at..]
            )
        }
        7 => {
            let at = floor_char(text, pick(rng, text.len() + 1));
            text[..at].to_string()
        }
        _ => {
            // A line of another file, at a random place.
            let donor: Vec<&str> = donors[pick(rng, donors.len())].lines().collect();
            let line = donor[pick(rng, donor.len())];
            let mut v = lines.clone();
            v.insert(pick(rng, lines.len() + 1).min(v.len()), line);
            v.join("\n")
        }
    }
}

/// Apply 1–4 mutations.
fn mutant(base: &str, rng: &mut ChaCha8Rng, donors: &[&str]) -> String {
    let mut t = base.to_string();
    let n = if rng.random_bool(0.5) {
        1
    } else {
        rng.random_range(2..=4)
    };
    for _ in 0..n {
        t = mutate(&t, rng, donors);
    }
    t
}

enum Outcome {
    Ok,
    Err(String),
}

fn check(kind: &str, input: &str, f: impl FnOnce() -> Outcome, failures: &mut Vec<String>) -> bool {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Outcome::Ok) => true,
        Ok(Outcome::Err(m)) if !m.trim().is_empty() => false,
        Ok(Outcome::Err(_)) => {
            failures.push(format!("{kind}: empty error message for input:\n{input}\n"));
            false
        }
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            failures.push(format!("{kind}: panic `{msg}` for input:\n{input}\n"));
            false
        }
    }
}

#[test]
fn mutated_vehicle_and_sweep_files_never_panic() {
    let cases = env_u64("RIDESWEEP_FUZZ_CASES", 3000);
    let seed = env_u64("RIDESWEEP_FUZZ_SEED", 1977);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let donors: Vec<&str> = SWEEPS.iter().copied().chain([VEHICLE]).collect();
    let mut failures = Vec::new();
    let (mut accepted, mut refused) = (0u64, 0u64);
    for case in 0..cases {
        // A third vehicles, two thirds sweeps (whose checks reach further).
        if case % 3 == 0 {
            let input = mutant(VEHICLE, &mut rng, &donors);
            let ok = check(
                "Vehicle::from_toml",
                &input,
                || match Vehicle::from_toml(&input, "fuzz.toml") {
                    Ok(_) => Outcome::Ok,
                    Err(e) => Outcome::Err(e.to_string()),
                },
                &mut failures,
            );
            if ok {
                accepted += 1
            } else {
                refused += 1
            }
        } else {
            let base = SWEEPS[rng.random_range(0..SWEEPS.len())];
            let input = mutant(base, &mut rng, &donors);
            let ok = check(
                "Plan::from_toml",
                &input,
                || match Plan::from_toml(&input, "fuzz.toml", None) {
                    Ok(plan) => {
                        // What a sweep does next with a valid plan.
                        let _ = plan.count();
                        if let Err(e) = try_metric_spec(&plan) {
                            return Outcome::Err(e.to_string());
                        }
                        if let Points::Samples(s) = &plan.points {
                            for d in &s.distributions {
                                if let Err(m) = check_distribution(d) {
                                    return Outcome::Err(m);
                                }
                            }
                            let mut out = Vec::new();
                            if let Err(e) = draw_samples(&s.distributions, s.seed, 0, 4, &mut out) {
                                return Outcome::Err(e.to_string());
                            }
                        }
                        match plan.family.parametric() {
                            Ok(_) => Outcome::Ok,
                            Err(e) => Outcome::Err(e.to_string()),
                        }
                    }
                    Err(e) => Outcome::Err(e.to_string()),
                },
                &mut failures,
            );
            if ok {
                accepted += 1
            } else {
                refused += 1
            }
        }
        if failures.len() >= 5 {
            break;
        }
    }
    eprintln!("{cases} cases (seed {seed}): {accepted} accepted, {refused} refused with a message");
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
    // The mutations must exercise both outcomes, or the test proves little.
    assert!(
        accepted > cases / 20 && refused > cases / 4,
        "{accepted} accepted, {refused} refused"
    );
}

#[test]
fn the_unmutated_files_are_valid() {
    Vehicle::from_toml(VEHICLE, "tracv-1977.toml").unwrap();
    for (k, text) in SWEEPS.iter().enumerate() {
        let plan = Plan::from_toml(text, &format!("sweep {k}"), None).unwrap();
        try_metric_spec(&plan).unwrap();
    }
}

#[test]
fn the_number_scanner_finds_the_numbers() {
    let t = "a = 1.5\nb = [-2, 3e4]\nname_2 = \"x\"\n";
    let n: Vec<&str> = numbers(t).iter().map(|&(s, e)| &t[s..e]).collect();
    assert_eq!(n, ["1.5", "-2", "3e4"]);
}
