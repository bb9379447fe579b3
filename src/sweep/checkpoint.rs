//! The checkpoint of a sweep: every completed chunk as its own file, so that a
//! run killed at any moment (`kill -9`, a lost node, a full disk) loses at most
//! the chunks in flight, and `--resume` or `ridesweep merge` can rebuild the
//! outputs from what is on disk.
//!
//! Layout, under the output directory:
//!
//! ```text
//! checkpoint/manifest.json          what is being computed (written once, atomically)
//! checkpoint/progress.json          chunks done, seconds spent, adapters (rewritten atomically per chunk)
//! checkpoint/chunk-0000000042.bin   chunk 42: points 42·chunk_points .. (written to NAME.tmpPID, synced, renamed)
//! ```
//!
//! A chunk file is a 32-byte header — `RSWCHNK1`, then the first point, the
//! number of points and the number of columns as little-endian u64 — and the
//! rows: for each point its parameters then its record, f64 little-endian. The
//! global index of row r is `first + r`; no index column is stored. A chunk
//! file under its final name is complete by construction (rename after sync);
//! its size and header are still checked whenever it is read, and leftovers
//! under temporary names are deleted when a run resumes.
//!
//! The manifest pins the plan (the sweep file's text and its FNV-1a hash, a hash
//! of the parsed vehicle, the point count, chunk size and columns), the shard
//! (K of N and its chunk range), the backend and the precision. A run resumes,
//! and shards merge, only when all of these agree.
use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::output::{create_dir, is_temp_name, path_error, write_atomic, write_atomic_with};
use super::plan::Plan;
use super::shard::Shard;

/// Version of the checkpoint layout.
pub const FORMAT: u32 = 1;
const MAGIC: &[u8; 8] = b"RSWCHNK1";
const HEADER: u64 = 32;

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
    fnv1a(format!("{:?}", plan.family.vehicle).as_bytes())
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
    pub precision: String,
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
            || manifest.points > super::plan::MAX_POINTS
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

    /// Expected header of chunk `c`.
    fn header(&self, c: u64) -> [u8; HEADER as usize] {
        let (first, count) = self.manifest.chunk_span(c);
        let mut h = [0u8; HEADER as usize];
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

    /// Write chunk `c` (its rows, row-major) atomically.
    pub fn write_chunk(&self, c: u64, rows: &[f64]) -> io::Result<()> {
        let want = (self.expected_len(c) - HEADER) / 8;
        if rows.len() as u64 != want {
            return Err(io::Error::other(format!(
                "chunk {c}: {} values, expected {want}",
                rows.len()
            )));
        }
        let header = self.header(c);
        write_atomic_with(&self.chunk_path(c), |w| {
            w.write_all(&header)?;
            let mut bytes = Vec::with_capacity(1 << 16);
            for block in rows.chunks(8192) {
                bytes.clear();
                for x in block {
                    bytes.extend_from_slice(&x.to_le_bytes());
                }
                w.write_all(&bytes)?;
            }
            Ok(())
        })
    }

    /// Whether chunk `c` is on disk, complete: right size and header. A file of
    /// the wrong size or header is an error, not a missing chunk.
    pub fn has_chunk(&self, c: u64) -> Result<bool, CheckpointError> {
        let path = self.chunk_path(c);
        let mut f = match File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(path_error(&path, e).into()),
        };
        let len = f.metadata().map_err(|e| path_error(&path, e))?.len();
        let mut h = [0u8; HEADER as usize];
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

    /// The chunks of this checkpoint's range that are complete on disk.
    pub fn completed(&self) -> Result<Vec<u64>, CheckpointError> {
        let mut out = Vec::new();
        for c in self.manifest.chunks() {
            if self.has_chunk(c)? {
                out.push(c);
            }
        }
        Ok(out)
    }

    /// Read chunk `c` into `rows` (checked against the manifest).
    pub fn read_chunk(&self, c: u64, rows: &mut Vec<f64>) -> Result<(), CheckpointError> {
        let path = self.chunk_path(c);
        let bytes = fs::read(&path).map_err(|e| path_error(&path, e))?;
        if bytes.len() as u64 != self.expected_len(c) || bytes[..HEADER as usize] != self.header(c)
        {
            return Err(self.corrupt(
                &path,
                format!("not chunk {c} of this run; delete it to recompute the chunk"),
            ));
        }
        rows.clear();
        rows.extend(
            bytes[HEADER as usize..]
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes"))),
        );
        Ok(())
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
            precision: "f64".into(),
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
