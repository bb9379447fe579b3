//! What a sweep concludes from its points, without keeping them: counts, the
//! worst point, the map cells of the first two axes, the histogram and pole
//! cloud samples of a Monte Carlo run, and the records of the verification
//! pool.
//!
//! This file exists so that a sweep of 10⁹ points needs neither 10⁹ rows on
//! disk nor in memory: the [`Accumulator`] is a fixed-size state whose size
//! depends on the map and sample caps, never on the number of points, and
//! every operation on it is **commutative and associative on exact values**
//! (integer counts, maxima and minima under `f64::total_cmp`, the worst point
//! with ties going to the smaller index, samples and verification records
//! stored at their point index). Folding the same points in any order, in any
//! grouping — one run, a resumed run, the shards of a job array merged — gives
//! the same state to the bit, which is what makes their outputs byte-identical.
//! The state serialises to bytes for the checkpoint's `reduction.bin`
//! (`checkpoint.rs` adds the header and checksum).
use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::eval::metrics::{MetricSpec, RecordLayout};
use crate::family::parametric::ParametricSystem;
use crate::sweep::plan::{Plan, Points};
use crate::sweep::spec::{column_names, grid_axes};

/// A point singled out by a reduction: (index, params, value).
pub type WorstPoint = (u64, Vec<f64>, f64);

/// Everything a run concludes from its records.
pub struct RunStats {
    pub evaluated: u64,
    pub stable: u64,
    pub unconverged: u64,
    pub elapsed_s: f64,
    pub interrupted: bool,
    /// Point with the largest spectral abscissa: (index, params, abscissa),
    /// among the points that have one (NaN = absent is ignored; of equal
    /// values the smallest index); `None` when no point has one.
    pub worst: Option<(u64, Vec<f64>, f64)>,
    /// Per map metric, the worst point in the metric's own direction
    /// ([`Reduction::of`]: max, or min for `min_damping`): (index, params,
    /// value), absent values ignored, ties to the smaller index.
    pub worst_by_metric: Vec<(String, Option<WorstPoint>)>,
    /// Each map metric on the first two axes, each cell reduced over the
    /// steps of the other axes as [`Reduction::of`] the metric says (the
    /// worst value in its direction; [`STABLE_FRACTION_MAP`] as a fraction).
    pub maps: Vec<(String, Vec<f64>)>,
    /// Monte Carlo: each map metric's values at the first
    /// [`MAX_HISTOGRAM`] samples (absent values left out), in index order.
    pub histograms: Vec<(String, Vec<f64>)>,
    /// Monte Carlo: eigenvalues of the first [`MAX_POLE_SAMPLES`] samples.
    pub poles: Vec<(f64, f64)>,
    /// Records of the verification points: (index, params, record).
    pub verify: Vec<(u64, Vec<f64>, Vec<f64>)>,
}

/// Metrics of a TRACV sweep drawn as maps (grids) or histograms (samples),
/// when present (a model sweep: [`map_metric`]).
pub const MAP_METRICS: [&str; 6] = [
    "spectral_abscissa",
    "min_damping",
    "rms_accel_g_cg",
    "iso_margin_cg",
    "rms_gap_in_le",
    "rms_gap_in_te",
];
/// Whether column `name` of `plan`'s records is drawn as a map or histogram:
/// [`MAP_METRICS`] for TRACV; for a model, the eigen metrics and every
/// output's rms and ISO margin.
pub fn map_metric(plan: &Plan, name: &str) -> bool {
    if plan.family.model().is_some() {
        matches!(name, "spectral_abscissa" | "min_damping")
            || name.starts_with("rms_")
            || name.starts_with("iso_margin_")
    } else {
        MAP_METRICS.contains(&name)
    }
}

/// The map of the fraction of stable points per cell of the first two axes,
/// drawn when a grid has three or more axes.
pub const STABLE_FRACTION_MAP: &str = "stable_fraction";

/// Most cells of a map (first two axes); a larger grid draws no maps.
pub const MAX_MAP_CELLS: u64 = 1 << 24;
/// Monte Carlo histograms hold the samples of the points below this index.
pub const MAX_HISTOGRAM: u64 = 2_000_000;
/// The pole cloud holds the eigenvalues of the samples below this index.
pub const MAX_POLE_SAMPLES: u64 = 20_000;
/// Records kept for `--verify`: the first N of this many seeded draws are the
/// points `--verify N` checks, so a shard or a reductions-only run can be
/// verified later (`ridesweep merge --verify N`).
pub const VERIFY_POOL: usize = 1000;

/// How a map cell of the first two axes reduces the points of the other axes:
/// the worst value in the metric's own direction, or (stability) a fraction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduction {
    /// Larger is worse: spectral abscissa, rms, ISO margin, peak PSD.
    Max,
    /// Smaller is worse: minimum damping ratio.
    Min,
    /// The fraction of the cell's points that are stable.
    Fraction,
}

impl Reduction {
    /// The reduction of a map metric (by name; unknown metrics reduce by max).
    pub fn of(metric: &str) -> Reduction {
        match metric {
            "min_damping" => Reduction::Min,
            STABLE_FRACTION_MAP => Reduction::Fraction,
            // spectral_abscissa, rms_*, iso_margin_*, peak_psd_*, wk_*: larger is worse.
            _ => Reduction::Max,
        }
    }

    /// Words for a figure and its CSV: "max", "min", "fraction stable".
    pub fn words(self) -> &'static str {
        match self {
            Reduction::Max => "max",
            Reduction::Min => "min",
            Reduction::Fraction => "fraction stable",
        }
    }

    /// Whether `x` is worse than the cell's value so far (NaN = absent: never
    /// worse, and anything is worse than an absent value). `total_cmp` orders
    /// −0 below +0, so the kept value does not depend on the order of equals.
    pub fn worse(self, x: f64, so_far: f64) -> bool {
        use std::cmp::Ordering::{Greater, Less};
        !x.is_nan()
            && (so_far.is_nan()
                || match self {
                    Reduction::Max => x.total_cmp(&so_far) == Greater,
                    Reduction::Min => x.total_cmp(&so_far) == Less,
                    Reduction::Fraction => false,
                })
    }
}

/// The seeded draws of the verification pool, distinct, in draw order (the
/// first N are what `--verify N` checks: N points, or every point of a sweep
/// of fewer). A repeated draw is skipped; the draws before it are those of
/// v0.2, so records kept by a v0.2 run are still found.
fn verify_pool(total: u64) -> Vec<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5EED);
    let size = VERIFY_POOL.min(usize::try_from(total).unwrap_or(usize::MAX));
    let mut seen = std::collections::HashSet::with_capacity(size);
    let mut pool = Vec::with_capacity(size);
    while pool.len() < size {
        let i = rng.random_range(0..total);
        if seen.insert(i) {
            pool.push(i);
        }
    }
    pool
}

/// The fixed-size, order-independent state of a sweep's reductions (see the
/// module doc). Build it with [`Accumulator::new`], fold rows in with
/// [`Accumulator::add`] (each point once, in any order) or whole states with
/// [`Accumulator::merge`], and conclude with [`Accumulator::finish`].
#[derive(Clone, Debug, PartialEq)]
pub struct Accumulator {
    np: usize,
    stride: usize,
    map_idx: Vec<usize>,
    map_names: Vec<String>,
    map_reductions: Vec<Reduction>,
    /// Cells of the first two axes, when there are maps.
    cells: Option<u64>,
    maps: Vec<Vec<f64>>,
    /// Three or more axes: per cell, (stable points, points).
    stable_cells: Option<Vec<(u64, u64)>>,
    /// Samples: per map metric, the value of each point below `hist_len`.
    hist_len: u64,
    hist: Vec<Vec<f64>>,
    /// Samples with eigenvalue columns: (first column, n states), and the
    /// eigenvalues of each point below `pole_len` (re, im interleaved).
    eigenvalues: Option<(usize, usize)>,
    pole_len: u64,
    poles: Vec<f64>,
    /// The verification pool (draw order), and the records of its points seen
    /// so far (params then record).
    pool: Vec<u64>,
    pool_sorted: Vec<u64>,
    verify: BTreeMap<u64, Vec<f64>>,
    evaluated: u64,
    stable: u64,
    unconverged: u64,
    worst: Option<(u64, Vec<f64>, f64)>,
    /// Per map metric (as `map_idx`), the worst point in its direction.
    worst_by_metric: Vec<Option<WorstPoint>>,
}

impl Accumulator {
    /// The empty state for a plan's points and records.
    pub fn new(plan: &Plan, sys: &ParametricSystem, spec: &MetricSpec) -> Self {
        let layout = RecordLayout::new(sys.n_states, sys.n_outputs, spec);
        let (_, metric_names) = column_names(plan, &layout);
        let total = plan.count();
        let axes = grid_axes(plan);
        let (map_idx, map_names): (Vec<usize>, Vec<String>) = metric_names
            .iter()
            .enumerate()
            .filter(|(_, m)| map_metric(plan, m))
            .map(|(i, m)| (i, m.clone()))
            .unzip();
        let (mx, my) = match axes.as_slice() {
            [a, b, ..] => (a.steps as u64, b.steps as u64),
            [a] => (a.steps as u64, 1),
            [] => (0, 0),
        };
        let cells = (!axes.is_empty() && mx * my <= MAX_MAP_CELLS).then_some(mx * my);
        let stable_cells = cells
            .filter(|_| axes.len() > 2)
            .map(|n| vec![(0u64, 0u64); n as usize]);
        let samples = matches!(plan.points, Points::Samples(_));
        let hist_len = if samples { total.min(MAX_HISTOGRAM) } else { 0 };
        let eigenvalues = layout.eigenvalues.map(|e| (e, layout.n_states));
        let pole_len = match (samples, eigenvalues) {
            (true, Some(_)) => total.min(MAX_POLE_SAMPLES),
            _ => 0,
        };
        let n_eig = eigenvalues.map_or(0, |e| e.1);
        let n_maps = map_idx.len();
        Accumulator {
            np: sys.vars.len(),
            stride: layout.len(),
            map_reductions: map_names.iter().map(|m| Reduction::of(m)).collect(),
            maps: match cells {
                Some(n) => vec![vec![f64::NAN; n as usize]; map_idx.len()],
                None => Vec::new(),
            },
            hist: vec![vec![f64::NAN; hist_len as usize]; map_idx.len()],
            map_idx,
            map_names,
            cells,
            stable_cells,
            hist_len,
            eigenvalues,
            pole_len,
            poles: vec![f64::NAN; pole_len as usize * 2 * n_eig],
            pool_sorted: {
                let mut v = verify_pool(total);
                v.sort_unstable();
                v.dedup();
                v
            },
            pool: verify_pool(total),
            verify: BTreeMap::new(),
            evaluated: 0,
            stable: 0,
            unconverged: 0,
            worst: None,
            worst_by_metric: vec![None; n_maps],
        }
    }

    /// Values per row: parameters, then the record.
    pub fn row_width(&self) -> usize {
        self.np + self.stride
    }

    /// Points folded in so far.
    pub fn evaluated(&self) -> u64 {
        self.evaluated
    }

    /// Fold in the rows of points `first ..` (each point exactly once over
    /// the life of the state, in any order).
    pub fn add(&mut self, first: u64, rows: &[f64]) {
        let np = self.np;
        let width = self.row_width();
        for (j, row) in rows.chunks_exact(width).enumerate() {
            let i = first + j as u64;
            let (p, rec) = row.split_at(np);
            let a = rec[RecordLayout::SPECTRAL_ABSCISSA];
            let stable = rec[RecordLayout::STABLE] == 1.0;
            self.stable += u64::from(stable);
            self.unconverged += u64::from(rec[RecordLayout::CONVERGED] != 1.0);
            if !a.is_nan() && self.worst.as_ref().is_none_or(|w| worse_point(i, a, w)) {
                self.worst = Some((i, p.to_vec(), a));
            }
            for ((col, red), w) in self
                .map_idx
                .iter()
                .zip(&self.map_reductions)
                .zip(self.worst_by_metric.iter_mut())
            {
                let x = rec[*col];
                if !x.is_nan() && w.as_ref().is_none_or(|w| worse_in(*red, i, x, w)) {
                    *w = Some((i, p.to_vec(), x));
                }
            }
            if let Some(n) = self.cells {
                let cell = (i % n) as usize;
                for ((col, red), grid) in self
                    .map_idx
                    .iter()
                    .zip(&self.map_reductions)
                    .zip(self.maps.iter_mut())
                {
                    let x = rec[*col];
                    if red.worse(x, grid[cell]) {
                        grid[cell] = x;
                    }
                }
                if let Some(sc) = &mut self.stable_cells {
                    sc[cell].1 += 1;
                    sc[cell].0 += u64::from(stable);
                }
            }
            if i < self.hist_len {
                for (col, h) in self.map_idx.iter().zip(self.hist.iter_mut()) {
                    h[i as usize] = rec[*col];
                }
            }
            if let (true, Some((e, n))) = (i < self.pole_len, self.eigenvalues) {
                let at = i as usize * 2 * n;
                self.poles[at..at + 2 * n].copy_from_slice(&rec[e..e + 2 * n]);
            }
        }
        let count = (rows.len() / width) as u64;
        let from = self.pool_sorted.partition_point(|&i| i < first);
        for &i in self.pool_sorted[from..]
            .iter()
            .take_while(|&&i| i < first + count)
        {
            let at = (i - first) as usize * width;
            self.verify.insert(i, rows[at..at + width].to_vec());
        }
        self.evaluated += count;
    }

    /// Fold in another state of the same plan (disjoint points).
    pub fn merge(&mut self, other: Accumulator) -> Result<(), String> {
        if !self.same_shape(&other) {
            return Err("the reduction states are of different plans".into());
        }
        self.evaluated += other.evaluated;
        self.stable += other.stable;
        self.unconverged += other.unconverged;
        if let Some((i, p, a)) = other.worst {
            if self.worst.as_ref().is_none_or(|w| worse_point(i, a, w)) {
                self.worst = Some((i, p, a));
            }
        }
        for ((red, mine), theirs) in self
            .map_reductions
            .iter()
            .zip(self.worst_by_metric.iter_mut())
            .zip(other.worst_by_metric)
        {
            if let Some((i, p, x)) = theirs {
                if mine.as_ref().is_none_or(|w| worse_in(*red, i, x, w)) {
                    *mine = Some((i, p, x));
                }
            }
        }
        for ((red, mine), theirs) in self
            .map_reductions
            .iter()
            .zip(self.maps.iter_mut())
            .zip(&other.maps)
        {
            for (m, &t) in mine.iter_mut().zip(theirs) {
                if red.worse(t, *m) {
                    *m = t;
                }
            }
        }
        if let (Some(mine), Some(theirs)) = (&mut self.stable_cells, &other.stable_cells) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                m.0 += t.0;
                m.1 += t.1;
            }
        }
        for (mine, theirs) in self.hist.iter_mut().zip(&other.hist) {
            take_present(mine, theirs);
        }
        take_present(&mut self.poles, &other.poles);
        self.verify.extend(other.verify);
        Ok(())
    }

    fn same_shape(&self, o: &Accumulator) -> bool {
        self.np == o.np
            && self.stride == o.stride
            && self.map_idx == o.map_idx
            && self.cells == o.cells
            && self.stable_cells.as_ref().map(Vec::len) == o.stable_cells.as_ref().map(Vec::len)
            && self.hist_len == o.hist_len
            && self.pole_len == o.pole_len
            && self.eigenvalues == o.eigenvalues
            && self.pool == o.pool
    }

    /// The conclusions, with the records of the first `verify` draws of the
    /// verification pool (those that were evaluated).
    pub fn finish(self, elapsed_s: f64, interrupted: bool, verify: usize) -> RunStats {
        let mut want: Vec<u64> = self.pool.iter().take(verify).copied().collect();
        want.sort_unstable();
        want.dedup();
        let np = self.np;
        let verify = want
            .iter()
            .filter_map(|i| self.verify.get(i).map(|row| (i, row)))
            .map(|(&i, row)| (i, row[..np].to_vec(), row[np..].to_vec()))
            .collect();
        let mut maps: Vec<(String, Vec<f64>)> =
            self.map_names.iter().cloned().zip(self.maps).collect();
        if let Some(sc) = self.stable_cells {
            let fraction = sc
                .iter()
                .map(|&(k, n)| if n > 0 { k as f64 / n as f64 } else { f64::NAN })
                .collect();
            maps.push((STABLE_FRACTION_MAP.to_string(), fraction));
        }
        let histograms = if self.hist_len > 0 {
            self.map_names
                .iter()
                .cloned()
                .zip(
                    self.hist
                        .into_iter()
                        .map(|h| h.into_iter().filter(|v| !v.is_nan()).collect()),
                )
                .collect()
        } else {
            Vec::new()
        };
        let poles = self
            .poles
            .chunks_exact(2)
            .map(|p| (p[0], p[1]))
            .filter(|p| !p.0.is_nan())
            .collect();
        RunStats {
            evaluated: self.evaluated,
            stable: self.stable,
            unconverged: self.unconverged,
            elapsed_s,
            interrupted,
            worst: self.worst,
            worst_by_metric: self
                .map_names
                .iter()
                .cloned()
                .zip(self.worst_by_metric)
                .collect(),
            maps,
            histograms,
            poles,
            verify,
        }
    }

    /// The state as bytes (little-endian; see [`Accumulator::load`]).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Bytes(Vec::new());
        w.u64(self.evaluated);
        w.u64(self.stable);
        w.u64(self.unconverged);
        for worst in std::iter::once(&self.worst).chain(&self.worst_by_metric) {
            match worst {
                Some((i, p, a)) => {
                    w.u64(1);
                    w.u64(*i);
                    w.f64s(p);
                    w.f64s(&[*a]);
                }
                None => w.u64(0),
            }
        }
        for m in &self.maps {
            w.f64s(m);
        }
        if let Some(sc) = &self.stable_cells {
            w.u64(sc.len() as u64);
            for &(k, n) in sc {
                w.u64(k);
                w.u64(n);
            }
        }
        for h in &self.hist {
            w.f64s(h);
        }
        w.f64s(&self.poles);
        w.u64(self.verify.len() as u64);
        for (i, row) in &self.verify {
            w.u64(*i);
            w.f64s(row);
        }
        w.0
    }

    /// Replace this (fresh) state's values by those of `bytes`, which must be
    /// [`Accumulator::to_bytes`] of a state of the same plan.
    pub fn load(&mut self, bytes: &[u8]) -> Result<(), String> {
        let mut r = Reader { bytes, at: 0 };
        let mut s = self.clone();
        s.evaluated = r.u64()?;
        s.stable = r.u64()?;
        s.unconverged = r.u64()?;
        let mut worst = || -> Result<Option<WorstPoint>, String> {
            match r.u64()? {
                0 => Ok(None),
                1 => {
                    let i = r.u64()?;
                    let p = r.f64s(self.np)?;
                    let a = r.f64s(1)?[0];
                    Ok(Some((i, p, a)))
                }
                _ => Err("bad worst-point flag".into()),
            }
        };
        s.worst = worst()?;
        for w in s.worst_by_metric.iter_mut() {
            *w = worst()?;
        }
        for m in &mut s.maps {
            *m = r.f64s(m.len())?;
        }
        if let Some(sc) = &mut s.stable_cells {
            if r.u64()? != sc.len() as u64 {
                return Err("stable-cell count differs from the plan's".into());
            }
            for c in sc.iter_mut() {
                *c = (r.u64()?, r.u64()?);
            }
        }
        for h in &mut s.hist {
            *h = r.f64s(h.len())?;
        }
        s.poles = r.f64s(s.poles.len())?;
        let nv = r.u64()?;
        if nv > VERIFY_POOL as u64 {
            return Err("too many verification records".into());
        }
        let width = self.row_width();
        for _ in 0..nv {
            let i = r.u64()?;
            let row = r.f64s(width)?;
            s.verify.insert(i, row);
        }
        if r.at != bytes.len() {
            return Err(format!("{} bytes left over", bytes.len() - r.at));
        }
        *self = s;
        Ok(())
    }
}

/// Whether point `i` with abscissa `a` replaces the worst point `w` so far:
/// larger, or equal and earlier (so the result does not depend on order).
fn worse_point(i: u64, a: f64, w: &(u64, Vec<f64>, f64)) -> bool {
    a > w.2 || (a == w.2 && i < w.0)
}

/// Whether point `i` with value `x` replaces `w` as the worst in direction
/// `red`: strictly worse, or equal and earlier.
fn worse_in(red: Reduction, i: u64, x: f64, w: &(u64, Vec<f64>, f64)) -> bool {
    red.worse(x, w.2) || (x.total_cmp(&w.2) == std::cmp::Ordering::Equal && i < w.0)
}

/// Copy the present (non-NaN) values of `theirs` into `mine` (disjoint points).
fn take_present(mine: &mut [f64], theirs: &[f64]) {
    for (m, &t) in mine.iter_mut().zip(theirs) {
        if !t.is_nan() {
            *m = t;
        }
    }
}

struct Bytes(Vec<u8>);

impl Bytes {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    /// A length-prefixed run of f64 (bit patterns, so NaN round-trips).
    fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        self.0.reserve(v.len() * 8);
        for x in v {
            self.0.extend_from_slice(&x.to_bits().to_le_bytes());
        }
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn u64(&mut self) -> Result<u64, String> {
        let b = self
            .bytes
            .get(self.at..self.at + 8)
            .ok_or("the state ends early")?;
        self.at += 8;
        Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, String> {
        let len = self.u64()?;
        if len != n as u64 {
            return Err(format!("an array of {len} values where the plan has {n}"));
        }
        let b = self
            .bytes
            .get(self.at..self.at + 8 * n)
            .ok_or("the state ends early")?;
        self.at += 8 * n;
        Ok(b.chunks_exact(8)
            .map(|c| f64::from_bits(u64::from_le_bytes(c.try_into().expect("8 bytes"))))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::spec::metric_spec;

    /// `--verify N` checks N distinct points (issue 23: 50 checked 48, the
    /// draws being with replacement), or every point of a smaller sweep.
    #[test]
    fn the_verification_pool_is_distinct_and_full() {
        for total in [1u64, 7, 999, 1000, 1001, 2000, 1 << 40] {
            let pool = verify_pool(total);
            let distinct: std::collections::HashSet<_> = pool.iter().collect();
            assert_eq!(
                pool.len(),
                (VERIFY_POOL as u64).min(total) as usize,
                "{total}"
            );
            assert_eq!(distinct.len(), pool.len(), "{total}");
            assert!(pool.iter().all(|&i| i < total));
        }
    }

    const TWO_AXES: &str = r#"
title = "t"
suspension = "active"
[[axis]]
param = "path.h_r"
scale = [0.0, 2.0]
steps = 3
[[axis]]
param = "path.th_r"
scale = [0.0, 2.0]
steps = 1
[metrics]
ride = false
"#;

    /// Rows of points with these (spectral abscissa, converged) records.
    fn rows(acc: &Accumulator, records: &[(f64, f64)]) -> Vec<f64> {
        let mut out = Vec::new();
        for &(a, conv) in records {
            out.extend(std::iter::repeat_n(1.0, acc.np));
            let mut rec = vec![f64::NAN; acc.stride];
            rec[RecordLayout::SPECTRAL_ABSCISSA] = a;
            rec[RecordLayout::MIN_DAMPING] = if a.is_nan() { f64::NAN } else { -a };
            rec[RecordLayout::STABLE] = if a < 0.0 { 1.0 } else { 0.0 };
            rec[RecordLayout::CONVERGED] = conv;
            out.extend(rec);
        }
        out
    }

    fn state(text: &str) -> Accumulator {
        let plan = Plan::from_toml(text, "t", None).unwrap();
        let sys = plan.family.parametric().unwrap();
        Accumulator::new(&plan, &sys, &metric_spec(&plan))
    }

    #[test]
    fn the_worst_point_ignores_an_unconverged_point_0() {
        let mut acc = state(TWO_AXES);
        let r = rows(&acc, &[(f64::NAN, 0.0), (-0.5, 1.0), (-0.1, 1.0)]);
        acc.add(0, &r);
        let stats = acc.finish(0.0, false, 0);
        let (i, _, a) = stats.worst.clone().unwrap();
        assert_eq!((i, a), (2, -0.1));
        // Per metric, in its own direction: the least damping is the worst.
        let by = |m: &str| {
            let w = stats.worst_by_metric.iter().find(|(n, _)| n == m).unwrap();
            w.1.as_ref().map(|w| (w.0, w.2)).unwrap()
        };
        assert_eq!(by("min_damping"), (2, 0.1));
        assert_eq!(by("spectral_abscissa"), (2, -0.1));
        // The map cells: the absent point stays absent, min_damping is -a.
        let map = |m: &str| &stats.maps.iter().find(|(n, _)| n == m).unwrap().1;
        assert!(map("spectral_abscissa")[0].is_nan());
        assert_eq!(map("min_damping")[1..], [0.5, 0.1]);

        // Every point absent: no worst point at all.
        let mut acc = state(TWO_AXES);
        let r = rows(&acc, &[(f64::NAN, 0.0); 3]);
        acc.add(0, &r);
        assert!(acc.finish(0.0, false, 0).worst.is_none());
    }

    fn three_axes() -> String {
        TWO_AXES.replace(
            "steps = 1\n",
            "steps = 1\n[[axis]]\nparam = \"derivatives.CL_h\"\nscale = [0.9, 1.1]\nsteps = 2\n",
        )
    }

    const SIX: [(f64, f64); 6] = [
        (-0.5, 1.0),
        (0.2, 1.0),
        (f64::NAN, 0.0),
        (-0.1, 1.0),
        (-0.3, 1.0),
        (-0.4, 1.0),
    ];

    #[test]
    fn three_axis_cells_keep_the_worst_in_each_metrics_direction() {
        let mut acc = state(&three_axes());
        // Cells 0..3; points 3..6 are the second step of axis 3.
        let r = rows(&acc, &SIX);
        acc.add(0, &r);
        let stats = acc.finish(0.0, false, 0);
        let map = |m: &str| stats.maps.iter().find(|(n, _)| n == m).unwrap().1.clone();
        assert_eq!(map("spectral_abscissa"), [-0.1, 0.2, -0.4]);
        // min_damping = -a here: the worst is the smallest.
        assert_eq!(map("min_damping"), [0.1, -0.2, 0.4]);
        assert_eq!(map(STABLE_FRACTION_MAP), [1.0, 0.5, 0.5]);
    }

    /// Any order and grouping of the same points gives the same state, and
    /// the state survives its byte form.
    #[test]
    fn folding_is_order_independent_and_round_trips() {
        let text = three_axes();
        let mut one = state(&text);
        let r = rows(&one, &SIX);
        let w = one.row_width();
        one.add(0, &r);

        let mut a = state(&text);
        let mut b = state(&text);
        b.add(4, &r[4 * w..]);
        a.add(2, &r[2 * w..4 * w]);
        b.add(0, &r[..2 * w]);
        b.merge(a).unwrap();
        assert_eq!(b.to_bytes(), one.to_bytes());

        let mut back = state(&text);
        back.load(&one.to_bytes()).unwrap();
        assert_eq!(back.to_bytes(), one.to_bytes());
        let bytes = one.to_bytes();
        assert!(state(&text).load(&bytes[..bytes.len() - 1]).is_err());
        assert!(
            state(TWO_AXES).load(&bytes).is_err(),
            "another plan's state"
        );
        assert!(state(TWO_AXES).merge(one).is_err());
    }

    #[test]
    fn equal_worst_values_keep_the_smaller_index() {
        let mut acc = state(TWO_AXES);
        let r = rows(&acc, &[(-0.2, 1.0), (-0.2, 1.0), (-0.3, 1.0)]);
        let w = acc.row_width();
        acc.add(1, &r[w..2 * w]);
        acc.add(0, &r[..w]);
        assert_eq!(acc.finish(0.0, false, 0).worst.unwrap().0, 0);
        assert!(Reduction::Max.worse(0.0, -0.0) && !Reduction::Max.worse(-0.0, 0.0));
    }
}
