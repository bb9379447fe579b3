//! Joining the shard directories of one sweep (`sweep FILE --shard K/N --out
//! DIR`, e.g. a Slurm job array, see `sweeps/slurm-array.sh`) into the outputs
//! a single run on the same backend writes: the same points files, maps and
//! summary.json, byte for byte except the timing keys of `summary.json`
//! (`elapsed_s`, `points_per_s`, `adapter`).
//!
//! This file exists to refuse what cannot be joined — shards of different
//! plans, vehicles, chunk sizes, backends or precisions, a shard given twice, a
//! missing or incomplete shard — before anything is written, and to rebuild the
//! plan from the sweep file text the shards stored.
use std::path::PathBuf;

use crate::error::Error;

use crate::eval::metrics::RecordLayout;
use crate::sweep::driver::checked_spec;
use crate::sweep::outputs::assemble::{assemble, Assembled, Assembly, Source};
use crate::sweep::plan::Plan;
use crate::sweep::spec::column_names;
use crate::sweep::store::checkpoint::{vehicle_hash, Checkpoint, CheckpointError};
use crate::sweep::store::output::DirLock;
use crate::sweep::store::reduce::Accumulator;

/// What to join, and where.
#[derive(Clone, Debug)]
pub struct MergeRequest {
    /// The shard output directories, in any order (every K of 1..N once).
    pub dirs: Vec<PathBuf>,
    /// Output directory for the joined run.
    pub out: PathBuf,
    /// Directory for the maps (default: the output directory).
    pub figures: Option<PathBuf>,
    /// Points of the seeded pool to recompute on the CPU reference.
    pub verify: usize,
    pub no_maps: bool,
}

fn refuse(message: String) -> Error {
    Error::bad_input(anyhow::anyhow!(message))
}

/// Open and check the shards: one plan, every K of 1..N exactly once, each
/// complete. Returns them sorted by K.
fn open_shards(dirs: &[PathBuf]) -> Result<Vec<Checkpoint>, Error> {
    let mut shards = Vec::new();
    for d in dirs {
        match Checkpoint::open(d) {
            Ok(Some(c)) => shards.push(c),
            Ok(None) => {
                return Err(refuse(format!(
                    "{} holds no shard ({} is missing): give the --out directories of `ridesweep sweep FILE --shard K/N`",
                    d.display(),
                    Checkpoint::dir_of(d).join("manifest.json").display()
                )))
            }
            Err(e @ CheckpointError::Io(_)) => return Err(Error::other(e)),
            Err(e) => return Err(Error::bad_input(e)),
        }
    }
    let first = shards[0].clone();
    for s in &shards[1..] {
        if let Some(why) = s.manifest.plan_mismatch(&first.manifest) {
            return Err(refuse(format!(
                "cannot merge {} with {}: it {why}",
                s.out_dir().display(),
                first.out_dir().display()
            )));
        }
        if s.manifest.shard.n != first.manifest.shard.n {
            return Err(refuse(format!(
                "cannot merge {} (shard {}) with {} (shard {}): split into different numbers of shards",
                s.out_dir().display(),
                s.manifest.shard,
                first.out_dir().display(),
                first.manifest.shard
            )));
        }
    }
    shards.sort_by_key(|s| s.manifest.shard.k);
    for w in shards.windows(2) {
        if w[0].manifest.shard.k == w[1].manifest.shard.k {
            return Err(refuse(format!(
                "shard {} is given twice: {} and {}",
                w[0].manifest.shard,
                w[0].out_dir().display(),
                w[1].out_dir().display()
            )));
        }
    }
    let n = first.manifest.shard.n;
    if shards.len() as u64 != n {
        let have: Vec<u64> = shards.iter().map(|s| s.manifest.shard.k).collect();
        let missing: Vec<String> = (1..=n)
            .filter(|k| have.binary_search(k).is_err())
            .take(10)
            .map(|k| format!("{k}/{n}"))
            .collect();
        return Err(refuse(format!(
            "{} of {n} shards are missing (first missing: {}); run them with `ridesweep sweep FILE --shard K/{n} --out DIR`",
            n - shards.len() as u64,
            missing.join(", ")
        )));
    }
    for s in &shards {
        let m = &s.manifest;
        let done = s.completed().map_err(Error::bad_input)?.len() as u64;
        let want = m.end_chunk - m.first_chunk;
        if done != want {
            return Err(refuse(format!(
                "shard {} in {} is incomplete: {done} of {want} chunks; finish it with `ridesweep sweep {} --shard {} --out {} --resume`",
                m.shard,
                s.out_dir().display(),
                m.sweep.file,
                m.shard,
                s.out_dir().display()
            )));
        }
    }
    Ok(shards)
}

/// Join the shards in `req.dirs` into `req.out`: the outputs a single run
/// of the same plan on the same backend writes.
pub fn merge_shards(req: &MergeRequest) -> Result<(Plan, Assembled), Error> {
    let shards = open_shards(&req.dirs)?;
    let m = &shards[0].manifest;
    let base = m.sweep.base_dir.as_ref().map(PathBuf::from);
    let plan = Plan::from_toml(&m.sweep.text, &m.sweep.file, base.as_deref()).map_err(|e| {
        refuse(format!(
            "cannot rebuild the plan from the sweep file text stored in {}: {e}",
            shards[0].dir.join("manifest.json").display()
        ))
    })?;
    if vehicle_hash(&plan) != m.sweep.vehicle_fnv1a {
        return Err(refuse(format!(
            "the vehicle of {} has changed since the shards were computed (hash {}, now {})",
            m.sweep.file,
            m.sweep.vehicle_fnv1a,
            vehicle_hash(&plan)
        )));
    }
    let sys = plan.family.parametric().map_err(Error::bad_input)?;
    let spec = checked_spec(&plan, &sys)?;
    let layout = RecordLayout::new(sys.n_states, sys.n_outputs, &spec);
    let (p, metrics) = column_names(&plan, &layout);
    let header: Vec<String> = p.into_iter().chain(metrics).collect();
    if header != m.columns {
        return Err(refuse(format!(
            "the shards' columns differ from those of {} as this ridesweep builds it",
            m.sweep.file
        )));
    }
    if req.verify > 0 && m.backend == "cpu" {
        return Err(refuse(format!(
            "--verify {} checks GPU shards against the CPU reference; these shards were computed on the CPU backend, and there is no independent path to check the CPU reference against: drop --verify",
            req.verify
        )));
    }
    let mut adapters: Vec<String> = Vec::new();
    let mut elapsed_s = 0.0;
    for s in &shards {
        let prog = s.read_progress();
        elapsed_s += prog.elapsed_s();
        for a in prog.adapters() {
            if !adapters.contains(&a) {
                adapters.push(a);
            }
        }
    }
    let stem = std::path::Path::new(&m.sweep.file)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("sweep")
        .to_string();
    let source = if m.rows {
        Source::Chunks {
            ckpts: &shards,
            chunks: 0..m.n_chunks(),
        }
    } else {
        let mut all = Accumulator::new(&plan, &sys, &spec);
        for s in &shards {
            let (_, bytes) = s
                .read_reduction()
                .map_err(Error::bad_input)?
                .ok_or_else(|| refuse(format!("{} has no reduction state", s.dir.display())))?;
            let mut part = Accumulator::new(&plan, &sys, &spec);
            part.load(&bytes)
                .and_then(|()| all.merge(part))
                .map_err(|why| refuse(format!("{}: {why}", s.reduction_path().display())))?;
        }
        Source::State(Box::new(all))
    };
    std::fs::create_dir_all(&req.out)
        .map_err(|e| Error::io(anyhow::anyhow!("{}: {e}", req.out.display())))?;
    let _lock = DirLock::acquire(&req.out)?;
    let assembled = assemble(
        &Assembly {
            plan: &plan,
            sys: &sys,
            spec: &spec,
            out: &req.out,
            figures: req.figures.as_deref(),
            stem: &stem,
            no_maps: req.no_maps,
            verify: req.verify,
            backend: &m.backend,
            adapter: &adapters.join("; "),
            precision: m.precision,
            elapsed_s,
            interrupted: false,
        },
        source,
        || Ok(()),
    )?;
    Ok((plan, assembled))
}
