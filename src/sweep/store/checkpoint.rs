//! The checkpoint of a sweep: every completed chunk on disk, so that a run
//! killed at any moment (`kill -9`, a lost node or device, a full disk) loses
//! at most the chunks in flight, and `--resume` or `ridesweep merge` can build
//! the outputs from what is on disk.
//!
//! Layout, under the output directory:
//!
//! ```text
//! checkpoint/manifest.json          what is being computed (written once, atomically)
//! checkpoint/progress.json          chunks done, seconds spent, adapters (rewritten atomically)
//! checkpoint/chunk-0000000042.bin   rows mode: chunk 42, points 42·chunk_points .. (NAME.tmpPID, synced, renamed)
//! checkpoint/reduction.bin          reductions mode: the folded state and which chunks it holds
//! ```
//!
//! **Rows mode** (`[output] points = true`): a chunk file is a 40-byte header —
//! `RSWCHNK2`, then the first point, the number of points and the number of
//! columns as little-endian u64, then the CRC-32 (IEEE) of the first 32 header
//! bytes and the rows, as a u64 — and the rows: for each point its parameters
//! then its record, f64 little-endian. The global index of row r is
//! `first + r`.
//!
//! **Reductions mode** (`[output] points = false`, the default for large
//! sweeps): no rows are stored. Each completed chunk is folded into one
//! [`crate::sweep::store::reduce::Accumulator`], which is written to `reduction.bin`
//! — `RSWREDU1`, the folded chunk ranges, the state, and a CRC-32 of all of it
//! — atomically, after every chunk while the state is small and at most every
//! [`REDUCTION_SAVE_INTERVAL_S`] seconds when it is large, and whenever the
//! run stops. Disk and memory are then independent of the number of points.
//!
//! Every read checks the checksum: a flipped byte or a truncated file is found
//! and named. `--resume` deletes a damaged chunk (or a damaged state) and
//! recomputes it, saying so; `merge` refuses. Leftovers under temporary names
//! are deleted when a run resumes.
//!
//! The manifest pins the plan (the sweep file's text and its FNV-1a hash, a hash
//! of the parsed vehicle, the point count, chunk size, columns and mode), the
//! shard (K of N and its chunk range), the backend and the precision. A run
//! resumes, and shards merge, only when all of these agree.
use crate::error::{ErrorKind, Kinded};
use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::eval::precision::Precision;
use crate::sweep::plan::Plan;
use crate::sweep::shard::Shard;
use crate::sweep::store::output::{
    create_dir, is_temp_name, path_error, write_atomic, write_atomic_with,
};

/// Version of the checkpoint layout (2: checksummed chunks, reductions mode).
pub const FORMAT: u32 = 2;
const MAGIC: &[u8; 8] = b"RSWCHNK2";
/// Magic, first point, count, columns (the checksummed fields), then the CRC.
const HEADER: u64 = 40;
const REDUCTION_MAGIC: &[u8; 8] = b"RSWREDU1";
/// A large reduction state (over [`REDUCTION_SMALL_BYTES`]) is saved at most
/// this often; a kill loses at most this much work.
pub const REDUCTION_SAVE_INTERVAL_S: f64 = 10.0;
/// States up to this size are saved after every chunk.
pub const REDUCTION_SMALL_BYTES: usize = 4 << 20;

/// CRC-32 (IEEE) of the concatenation of `parts`.
fn crc32(parts: &[&[u8]]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    for p in parts {
        h.update(p);
    }
    h.finalize()
}

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{0}")]
    Io(#[from] io::Error),
    /// Unreadable or inconsistent checkpoint files.
    #[error("{path}: {message}")]
    Corrupt { path: String, message: String },
    /// The checkpoint is of another plan, shard, backend or precision.
    #[error("{dir}: {message}")]
    Mismatch { dir: String, message: String },
}

/// 64-bit FNV-1a, as 16 hex digits: a stable fingerprint (not a security hash).
pub fn fnv1a(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Which sweep a checkpoint belongs to, and enough to rebuild its plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepIdentity {
    /// The sweep file as named on the command line (the plan's `source`).
    pub file: String,
    /// Absolute directory of the sweep file (relative `vehicle` paths).
    pub base_dir: Option<String>,
    /// The sweep file's text.
    pub text: String,
    pub text_fnv1a: String,
    /// Hash of the parsed vehicle (built-in or from its file).
    pub vehicle_fnv1a: String,
}

impl SweepIdentity {
    pub fn new(text: &str, file: &str, base_dir: Option<&Path>, plan: &Plan) -> SweepIdentity {
        SweepIdentity {
            file: file.to_string(),
            base_dir: base_dir
                .map(|b| fs::canonicalize(b).unwrap_or_else(|_| b.to_path_buf()))
                .map(|b| b.display().to_string()),
            text: text.to_string(),
            text_fnv1a: fnv1a(text.as_bytes()),
            vehicle_fnv1a: vehicle_hash(plan),
        }
    }
}

/// Fingerprint of the plan's vehicle (its validated values, not its file text).
pub fn vehicle_hash(plan: &Plan) -> String {
    fnv1a(plan.family.fingerprint().as_bytes())
}

/// `checkpoint/manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: u32,
    pub ridesweep_version: String,
    pub sweep: SweepIdentity,
    pub points: u64,
    pub chunk_points: u64,
    /// Parameter names, then metric names: one per value of a row.
    pub columns: Vec<String>,
    pub shard: Shard,
    /// Chunks of this shard: `first_chunk .. end_chunk`.
    pub first_chunk: u64,
    pub end_chunk: u64,
    pub backend: String,
    pub precision: Precision,
    /// Rows mode (chunk files of rows) or reductions mode (`reduction.bin`).
    pub rows: bool,
}

impl Manifest {
    /// Number of chunks of the whole plan.
    pub fn n_chunks(&self) -> u64 {
        self.points.div_ceil(self.chunk_points.max(1))
    }

    pub fn chunks(&self) -> Range<u64> {
        self.first_chunk..self.end_chunk
    }

    /// First point and point count of chunk `c`.
    pub fn chunk_span(&self, c: u64) -> (u64, u64) {
        let first = c.saturating_mul(self.chunk_points);
        (
            first,
            self.chunk_points.min(self.points.saturating_sub(first)),
        )
    }

    /// Points of the chunks in `r`.
    pub fn points_in(&self, r: Range<u64>) -> u64 {
        r.map(|c| self.chunk_span(c).1).sum()
    }

    /// Why `self` (found on disk) cannot continue or join `other`: the first of
    /// plan, version, chunking, backend and precision that differs, as a
    /// predicate of "it" ("was made from a different sweep file (…)").
    pub fn plan_mismatch(&self, other: &Manifest) -> Option<String> {
        let (a, b) = (&self.sweep, &other.sweep);
        if a.text_fnv1a != b.text_fnv1a || a.text != b.text {
            return Some(format!(
                "was made from a different sweep file ({} with hash {}, not {} with hash {})",
                a.file, a.text_fnv1a, b.file, b.text_fnv1a
            ));
        }
        if a.vehicle_fnv1a != b.vehicle_fnv1a {
            return Some(format!(
                "was made with a different vehicle (hash {}, not {})",
                a.vehicle_fnv1a, b.vehicle_fnv1a
            ));
        }
        if self.format != other.format || self.ridesweep_version != other.ridesweep_version {
            return Some(format!(
                "was made by ridesweep {} (checkpoint format {}), not {} (format {})",
                self.ridesweep_version, self.format, other.ridesweep_version, other.format
            ));
        }
        if self.points != other.points || self.columns != other.columns {
            return Some(format!(
                "has {} points of {} columns, not {} of {}",
                self.points,
                self.columns.len(),
                other.points,
                other.columns.len()
            ));
        }
        if self.chunk_points != other.chunk_points {
            return Some(format!(
                "uses chunks of {} points, not {} (pass --chunk-points {})",
                self.chunk_points, other.chunk_points, self.chunk_points
            ));
        }
        if self.backend != other.backend || self.precision != other.precision {
            return Some(format!(
                "was computed on the {} backend in {}, not {} in {} (pass --backend {} --precision {})",
                self.backend,
                self.precision,
                other.backend,
                other.precision,
                self.backend,
                self.precision
            ));
        }
        None
    }
}

/// One invocation's share of the work, in `progress.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Session {
    pub adapter: String,
    pub chunks: u64,
    pub points: u64,
    pub elapsed_s: f64,
}

/// `checkpoint/progress.json`: informative (the chunk files are the truth).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub chunks_done: u64,
    pub chunks: u64,
    /// Every invocation that computed chunks, the current one last.
    pub sessions: Vec<Session>,
}

impl Progress {
    /// Seconds spent computing, over all sessions.
    pub fn elapsed_s(&self) -> f64 {
        self.sessions.iter().map(|s| s.elapsed_s).sum()
    }

    /// The distinct adapters of the sessions (each computed chunks), in order
    /// of first use.
    pub fn adapters(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for s in &self.sessions {
            if !out.contains(&s.adapter) {
                out.push(s.adapter.clone());
            }
        }
        out
    }
}

/// What [`Checkpoint::check_chunks`] found: the whole chunks, and each
/// deleted damaged file with what was wrong with it.
pub type ChunkCheck = (Vec<u64>, Vec<(PathBuf, String)>);

/// A set of chunk indices as sorted, disjoint, non-adjacent ranges (chunks
/// complete roughly in order, so there are few).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ChunkSet {
    pub ranges: Vec<Range<u64>>,
}

impl ChunkSet {
    pub fn contains(&self, c: u64) -> bool {
        let i = self.ranges.partition_point(|r| r.end <= c);
        self.ranges.get(i).is_some_and(|r| r.start <= c)
    }

    /// Add chunk `c` (no-op if present).
    pub fn insert(&mut self, c: u64) {
        if self.contains(c) {
            return;
        }
        let i = self.ranges.partition_point(|r| r.end < c);
        let joins_left = self.ranges.get(i).is_some_and(|r| r.end == c);
        if joins_left {
            self.ranges[i].end = c + 1;
            if self.ranges.get(i + 1).is_some_and(|r| r.start == c + 1) {
                let next = self.ranges.remove(i + 1);
                self.ranges[i].end = next.end;
            }
        } else if self.ranges.get(i).is_some_and(|r| r.start == c + 1) {
            self.ranges[i].start = c;
        } else {
            self.ranges.insert(i, c..c + 1);
        }
    }

    pub fn len(&self) -> u64 {
        self.ranges.iter().map(|r| r.end - r.start).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.ranges.is_empty()
    }

    pub fn iter(&self) -> impl Iterator<Item = u64> + '_ {
        self.ranges.iter().flat_map(|r| r.clone())
    }
}

/// A checkpoint directory and its manifest.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, CheckpointError> {
    let text = fs::read_to_string(path).map_err(|e| path_error(path, e))?;
    serde_json::from_str(&text).map_err(|e| CheckpointError::Corrupt {
        path: path.display().to_string(),
        message: format!("not a ridesweep checkpoint file: {e}"),
    })
}

impl Checkpoint {
    /// The checkpoint directory of output directory `out`.
    pub fn dir_of(out: &Path) -> PathBuf {
        out.join("checkpoint")
    }

    /// The output directory holding this checkpoint (a shard directory).
    pub fn out_dir(&self) -> &Path {
        self.dir.parent().unwrap_or(&self.dir)
    }

    /// Start a checkpoint under `out` (which must not hold one).
    pub fn create(out: &Path, manifest: Manifest) -> Result<Checkpoint, CheckpointError> {
        let dir = Checkpoint::dir_of(out);
        create_dir(&dir)?;
        let json = serde_json::to_string_pretty(&manifest).map_err(io::Error::other)?;
        write_atomic(&dir.join("manifest.json"), json.as_bytes())?;
        Ok(Checkpoint { dir, manifest })
    }

    /// The checkpoint under `out`, if there is one.
    pub fn open(out: &Path) -> Result<Option<Checkpoint>, CheckpointError> {
        let dir = Checkpoint::dir_of(out);
        let path = dir.join("manifest.json");
        if !path.exists() {
            return Ok(None);
        }
        let manifest: Manifest = read_json(&path)?;
        let n = manifest.n_chunks();
        if manifest.chunk_points == 0
            || manifest.points > crate::sweep::plan::MAX_POINTS
            || manifest.first_chunk > manifest.end_chunk
            || manifest.end_chunk > n
            || manifest.shard.k == 0
            || manifest.shard.k > manifest.shard.n
            || manifest.shard.chunks(n) != manifest.chunks()
        {
            return Err(CheckpointError::Corrupt {
                path: path.display().to_string(),
                message: "inconsistent chunk range or shard".into(),
            });
        }
        Ok(Some(Checkpoint { dir, manifest }))
    }

    pub fn chunk_path(&self, c: u64) -> PathBuf {
        self.dir.join(format!("chunk-{c:010}.bin"))
    }

    fn corrupt(&self, path: &Path, message: String) -> CheckpointError {
        CheckpointError::Corrupt {
            path: path.display().to_string(),
            message,
        }
    }

    /// The checksummed header fields of chunk `c` (magic, first, count, columns).
    fn header(&self, c: u64) -> [u8; 32] {
        let (first, count) = self.manifest.chunk_span(c);
        let mut h = [0u8; 32];
        h[..8].copy_from_slice(MAGIC);
        h[8..16].copy_from_slice(&first.to_le_bytes());
        h[16..24].copy_from_slice(&count.to_le_bytes());
        h[24..32].copy_from_slice(&(self.manifest.columns.len() as u64).to_le_bytes());
        h
    }

    fn expected_len(&self, c: u64) -> u64 {
        let (_, count) = self.manifest.chunk_span(c);
        let cols = self.manifest.columns.len() as u64;
        HEADER.saturating_add(count.saturating_mul(cols).saturating_mul(8))
    }

    /// Write chunk `c` (its rows, row-major) atomically, with its checksum.
    pub fn write_chunk(&self, c: u64, rows: &[f64]) -> io::Result<()> {
        let want = (self.expected_len(c) - HEADER) / 8;
        if rows.len() as u64 != want {
            return Err(io::Error::other(format!(
                "chunk {c}: {} values, expected {want}",
                rows.len()
            )));
        }
        let header = self.header(c);
        let mut payload = Vec::with_capacity(rows.len() * 8);
        for x in rows {
            payload.extend_from_slice(&x.to_le_bytes());
        }
        let crc = u64::from(crc32(&[&header, &payload]));
        write_atomic_with(&self.chunk_path(c), |w| {
            w.write_all(&header)?;
            w.write_all(&crc.to_le_bytes())?;
            w.write_all(&payload)
        })
    }

    /// Whether chunk `c` is on disk under its final name with the right size
    /// and header (cheap: the checksum is checked when it is read). A file of
    /// the wrong size or header is an error, not a missing chunk.
    pub fn has_chunk(&self, c: u64) -> Result<bool, CheckpointError> {
        let path = self.chunk_path(c);
        let mut f = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(path_error(&path, e).into()),
        };
        let len = f.metadata().map_err(|e| path_error(&path, e))?.len();
        let mut h = [0u8; 32];
        if len != self.expected_len(c) || f.read_exact(&mut h).is_err() || h != self.header(c) {
            return Err(self.corrupt(
                &path,
                format!(
                    "not chunk {c} of this run ({len} bytes, expected {}); delete it to recompute the chunk",
                    self.expected_len(c)
                ),
            ));
        }
        Ok(true)
    }

    /// Chunk `c`'s rows, if its file is whole: `Err(why)` names what is wrong
    /// (size, header or checksum).
    fn load_chunk(&self, c: u64, bytes: &[u8]) -> Result<(), String> {
        let n = HEADER as usize;
        if bytes.len() as u64 != self.expected_len(c) {
            return Err(format!(
                "{} bytes, expected {} (truncated or not of this run)",
                bytes.len(),
                self.expected_len(c)
            ));
        }
        if bytes[..32] != self.header(c) {
            return Err(format!("its header is not that of chunk {c} of this run"));
        }
        let stored = u64::from_le_bytes(bytes[32..n].try_into().expect("8 bytes"));
        let actual = u64::from(crc32(&[&bytes[..32], &bytes[n..]]));
        if stored != actual {
            return Err(format!(
                "checksum mismatch (stored {stored:08x}, computed {actual:08x}): the file is damaged"
            ));
        }
        Ok(())
    }

    /// Read chunk `c` into `rows`, checking size, header and checksum.
    pub fn read_chunk(&self, c: u64, rows: &mut Vec<f64>) -> Result<(), CheckpointError> {
        let path = self.chunk_path(c);
        let bytes = fs::read(&path).map_err(|e| path_error(&path, e))?;
        self.load_chunk(c, &bytes).map_err(|why| {
            self.corrupt(
                &path,
                format!(
                    "chunk {c}: {why}; `ridesweep sweep … --resume` in its directory recomputes it"
                ),
            )
        })?;
        rows.clear();
        rows.extend(
            bytes[HEADER as usize..]
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))),
        );
        Ok(())
    }

    /// Rows mode, for `--resume`: read every chunk file of the range in full,
    /// delete the damaged ones (wrong size, header or checksum) so that they
    /// are recomputed, and return the whole chunks and, per deleted file, its
    /// path and what was wrong.
    pub fn check_chunks(&self) -> Result<ChunkCheck, CheckpointError> {
        let mut whole = Vec::new();
        let mut damaged = Vec::new();
        for c in self.manifest.chunks() {
            let path = self.chunk_path(c);
            let bytes = match fs::read(&path) {
                Ok(b) => b,
                Err(e) if e.kind() == io::ErrorKind::NotFound => continue,
                Err(e) => return Err(path_error(&path, e).into()),
            };
            match self.load_chunk(c, &bytes) {
                Ok(()) => whole.push(c),
                Err(why) => {
                    fs::remove_file(&path).map_err(|e| path_error(&path, e))?;
                    damaged.push((path, why));
                }
            }
        }
        Ok((whole, damaged))
    }

    /// The chunks of this checkpoint's range that are complete on disk: chunk
    /// files (rows mode, size and header checked) or the chunks folded into
    /// `reduction.bin` (reductions mode, checksum checked).
    pub fn completed(&self) -> Result<Vec<u64>, CheckpointError> {
        if !self.manifest.rows {
            return Ok(match self.read_reduction()? {
                Some((set, _)) => set.iter().collect(),
                None => Vec::new(),
            });
        }
        let mut out = Vec::new();
        for c in self.manifest.chunks() {
            if self.has_chunk(c)? {
                out.push(c);
            }
        }
        Ok(out)
    }

    pub fn reduction_path(&self) -> PathBuf {
        self.dir.join("reduction.bin")
    }

    /// Write the reduction state `state` holding the chunks `folded`,
    /// atomically, with its checksum.
    pub fn write_reduction(&self, folded: &ChunkSet, state: &[u8]) -> io::Result<()> {
        let mut head = Vec::with_capacity(32 + 16 * folded.ranges.len());
        head.extend_from_slice(REDUCTION_MAGIC);
        head.extend_from_slice(&(folded.ranges.len() as u64).to_le_bytes());
        for r in &folded.ranges {
            head.extend_from_slice(&r.start.to_le_bytes());
            head.extend_from_slice(&r.end.to_le_bytes());
        }
        head.extend_from_slice(&(state.len() as u64).to_le_bytes());
        let crc = u64::from(crc32(&[&head, state]));
        write_atomic_with(&self.reduction_path(), |w| {
            w.write_all(&head)?;
            w.write_all(state)?;
            w.write_all(&crc.to_le_bytes())
        })
    }

    /// The reduction state and the chunks it holds, if `reduction.bin`
    /// exists; a damaged or foreign file is [`CheckpointError::Corrupt`].
    pub fn read_reduction(&self) -> Result<Option<(ChunkSet, Vec<u8>)>, CheckpointError> {
        let path = self.reduction_path();
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(path_error(&path, e).into()),
        };
        let bad = |why: String| self.corrupt(&path, why);
        let u64_at = |at: usize| -> Option<u64> {
            bytes
                .get(at..at + 8)
                .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
        };
        if bytes.len() < 32 || &bytes[..8] != REDUCTION_MAGIC {
            return Err(bad(
                "not a ridesweep reduction state (truncated or foreign)".into(),
            ));
        }
        let body = bytes.len() - 8;
        let stored = u64_at(body).expect("length checked");
        let actual = u64::from(crc32(&[&bytes[..body]]));
        if stored != actual {
            return Err(bad(format!(
                "checksum mismatch (stored {stored:08x}, computed {actual:08x}): the file is damaged or truncated"
            )));
        }
        let n = u64_at(8).expect("length checked") as usize;
        let mut set = ChunkSet::default();
        let mut at = 16;
        for _ in 0..n.min(body / 16) {
            let (Some(a), Some(b)) = (u64_at(at), u64_at(at + 8)) else {
                break;
            };
            set.ranges.push(a..b);
            at += 16;
        }
        let len = u64_at(at).map(|l| l as usize);
        let chunks = self.manifest.chunks();
        let ranges_ok = set.ranges.len() == n
            && set
                .ranges
                .iter()
                .all(|r| r.start < r.end && r.start >= chunks.start && r.end <= chunks.end)
            && set.ranges.windows(2).all(|w| w[0].end < w[1].start);
        if !ranges_ok || len != Some(body.saturating_sub(at + 8)) {
            return Err(bad("inconsistent chunk ranges or length".into()));
        }
        Ok(Some((set, bytes[at + 8..body].to_vec())))
    }

    /// Remove temporary files a killed run left behind.
    pub fn remove_temps(&self) -> io::Result<()> {
        for entry in fs::read_dir(&self.dir).map_err(|e| path_error(&self.dir, e))? {
            let entry = entry.map_err(|e| path_error(&self.dir, e))?;
            if entry.file_name().to_str().is_some_and(is_temp_name) {
                let p = entry.path();
                fs::remove_file(&p).map_err(|e| path_error(&p, e))?;
            }
        }
        Ok(())
    }

    pub fn read_progress(&self) -> Progress {
        read_json(&self.dir.join("progress.json")).unwrap_or_default()
    }

    pub fn write_progress(&self, p: &Progress) -> io::Result<()> {
        let json = serde_json::to_string_pretty(p).map_err(io::Error::other)?;
        write_atomic(&self.dir.join("progress.json"), json.as_bytes())
    }

    /// Delete the checkpoint (after the final files are in place).
    pub fn remove(self) -> io::Result<()> {
        fs::remove_dir_all(&self.dir).map_err(|e| path_error(&self.dir, e))
    }
}

impl Kinded for CheckpointError {
    /// A checkpoint of another plan, or one that cannot be read as one, is the
    /// user's to fix (another `--out`, delete it); failing to read or write it is I/O.
    fn kind(&self) -> ErrorKind {
        match self {
            CheckpointError::Io(_) => ErrorKind::Io,
            _ => ErrorKind::BadInput,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(points: u64, chunk_points: u64, shard: Shard) -> Manifest {
        let n = points.div_ceil(chunk_points);
        let r = shard.chunks(n);
        Manifest {
            format: FORMAT,
            ridesweep_version: "test".into(),
            sweep: SweepIdentity {
                file: "s.toml".into(),
                base_dir: None,
                text: "x".into(),
                text_fnv1a: fnv1a(b"x"),
                vehicle_fnv1a: fnv1a(b"v"),
            },
            points,
            chunk_points,
            columns: vec!["p".into(), "m".into()],
            shard,
            first_chunk: r.start,
            end_chunk: r.end,
            backend: "cpu".into(),
            precision: Precision::F64,
            rows: true,
        }
    }

    #[test]
    fn fnv1a_is_the_published_function() {
        assert_eq!(fnv1a(b""), "cbf29ce484222325");
        assert_eq!(fnv1a(b"a"), "af63dc4c8601ec8c");
    }

    #[test]
    fn chunks_round_trip_and_damage_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest(10, 4, Shard { k: 2, n: 2 });
        let ck = Checkpoint::create(dir.path(), m.clone()).unwrap();
        assert_eq!(ck.manifest.chunks(), 1..3);
        assert_eq!(ck.completed().unwrap(), Vec::<u64>::new());
        let rows: Vec<f64> = (0..8).map(|i| i as f64 * 0.5).collect();
        ck.write_chunk(1, &rows).unwrap();
        assert!(ck.write_chunk(2, &rows).is_err(), "chunk 2 holds 2 points");
        ck.write_chunk(2, &rows[..4]).unwrap();
        assert_eq!(ck.completed().unwrap(), vec![1, 2]);
        let mut back = Vec::new();
        ck.read_chunk(1, &mut back).unwrap();
        assert_eq!(back, rows);

        let again = Checkpoint::open(dir.path()).unwrap().unwrap();
        assert_eq!(again.manifest, m);
        assert!(again.manifest.plan_mismatch(&m).is_none());
        let mut other = m.clone();
        other.sweep.text = "y".into();
        other.sweep.text_fnv1a = fnv1a(b"y");
        assert!(m.plan_mismatch(&other).unwrap().contains("sweep file"));

        // A truncated chunk is an error that names the file.
        let p = ck.chunk_path(1);
        let bytes = fs::read(&p).unwrap();
        fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        let e = ck.completed().unwrap_err().to_string();
        assert!(e.contains("chunk-0000000001.bin"), "{e}");

        // Temporary leftovers are removed.
        fs::write(ck.dir.join("chunk-0000000002.bin.tmp77"), b"junk").unwrap();
        ck.remove_temps().unwrap();
        assert!(!ck.dir.join("chunk-0000000002.bin.tmp77").exists());
        assert!(ck.chunk_path(2).exists());
    }

    #[test]
    fn a_flipped_byte_is_found_and_resume_deletes_it() {
        let dir = tempfile::tempdir().unwrap();
        let ck = Checkpoint::create(dir.path(), manifest(10, 4, Shard::WHOLE)).unwrap();
        let rows: Vec<f64> = (0..8).map(f64::from).collect();
        ck.write_chunk(0, &rows).unwrap();
        ck.write_chunk(1, &rows).unwrap();
        let p = ck.chunk_path(1);
        let mut b = fs::read(&p).unwrap();
        b[50] ^= 1;
        fs::write(&p, b).unwrap();
        // Size and header are right: only the checksum finds it.
        assert!(ck.has_chunk(1).unwrap());
        let e = ck.read_chunk(1, &mut Vec::new()).unwrap_err().to_string();
        assert!(
            e.contains("checksum") && e.contains("chunk-0000000001.bin"),
            "{e}"
        );
        let (whole, damaged) = ck.check_chunks().unwrap();
        assert_eq!(whole, vec![0]);
        assert_eq!(damaged.len(), 1);
        assert!(!p.exists());
    }

    #[test]
    fn chunk_sets_merge_neighbours() {
        let mut s = ChunkSet::default();
        for c in [5, 3, 4, 9, 0, 1, 8, 4] {
            s.insert(c);
        }
        assert_eq!(s.ranges, vec![0..2, 3..6, 8..10]);
        s.insert(2);
        s.insert(7);
        s.insert(6);
        assert_eq!(s.ranges, vec![0..10]);
        assert_eq!(s.len(), 10);
        assert!(s.contains(9) && !s.contains(10));
    }

    #[test]
    fn reduction_states_round_trip_and_damage_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let mut m = manifest(100, 10, Shard { k: 2, n: 2 });
        m.rows = false;
        let ck = Checkpoint::create(dir.path(), m).unwrap();
        assert!(ck.read_reduction().unwrap().is_none());
        let mut set = ChunkSet::default();
        set.insert(5);
        set.insert(7);
        ck.write_reduction(&set, b"state bytes").unwrap();
        let (back, state) = ck.read_reduction().unwrap().unwrap();
        assert_eq!((back.clone(), state.as_slice()), (set, &b"state bytes"[..]));
        assert_eq!(ck.completed().unwrap(), vec![5, 7]);
        let p = ck.reduction_path();
        let b = fs::read(&p).unwrap();
        for bad in [b[..b.len() - 1].to_vec(), {
            let mut x = b.clone();
            x[20] ^= 4;
            x
        }] {
            fs::write(&p, bad).unwrap();
            let e = ck.read_reduction().unwrap_err().to_string();
            assert!(e.contains("reduction.bin"), "{e}");
        }
        // Chunks outside the shard's range are refused.
        let mut outside = ChunkSet::default();
        outside.insert(2);
        ck.write_reduction(&outside, b"").unwrap();
        assert!(ck.read_reduction().is_err());
    }

    #[test]
    fn a_damaged_manifest_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let ck = Checkpoint::create(dir.path(), manifest(10, 4, Shard::WHOLE)).unwrap();
        fs::write(ck.dir.join("manifest.json"), b"{\"format\": 1").unwrap();
        let e = Checkpoint::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("manifest.json"), "{e}");
        let mut m = manifest(10, 4, Shard::WHOLE);
        m.end_chunk = 7;
        fs::write(
            ck.dir.join("manifest.json"),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        assert!(Checkpoint::open(dir.path()).is_err());
    }
}
