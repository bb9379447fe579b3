//! A sweep's files: `points.csv` (and/or `points.npy` with `columns.json`)
//! written row by row from the completed chunks, and the atomic writes every
//! final file of a sweep goes through.
//!
//! Rows are streamed to `*.partial` files that are renamed into place only when
//! every row is written, so a reader never sees a half-written file under the
//! final name, and a failure (full disk, unwritable directory) leaves an earlier
//! file of that name untouched and removes the partial one. In the CSV an absent
//! metric (NaN: the ride metrics of an unstable or unconverged point,
//! `min_damping` without oscillatory modes) is an empty field; in the npy file it
//! is NaN. Values are printed in Rust's shortest round-trip form, so the CSV
//! holds every bit of the f64 records.
use crate::error::{ErrorKind, Kinded};
use std::fs::{self, File};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// Where the rows go, in increasing index order, when a run is assembled.
pub trait RecordSink {
    /// `rows`: count × (P parameters, then the record), points `first ..`.
    fn write(&mut self, first: u64, rows: &[f64]) -> std::io::Result<()>;
}

/// An I/O error that names the file it concerns.
pub fn path_error(path: &Path, e: io::Error) -> io::Error {
    io::Error::new(e.kind(), format!("{}: {e}", path.display()))
}

/// `create_dir_all`, with the directory named in the error.
pub fn create_dir(dir: &Path) -> io::Result<()> {
    fs::create_dir_all(dir).map_err(|e| path_error(dir, e))
}

/// Writes `points.csv` and/or `points.npy` under `dir`.
pub struct PointFiles {
    csv: Option<(csv::Writer<BufWriter<File>>, PathBuf)>,
    npy: Option<(BufWriter<File>, PathBuf, u64)>,
    columns: usize,
    dir: PathBuf,
}

/// Fixed size of the npy header (magic + length + dict, padded), so the shape
/// can be rewritten in place at the end.
const NPY_HEADER: usize = 128;

fn npy_header(rows: u64, cols: usize) -> Vec<u8> {
    let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    let mut h = Vec::with_capacity(NPY_HEADER);
    h.extend_from_slice(b"\x93NUMPY\x01\x00");
    let len = (NPY_HEADER - 10) as u16;
    h.extend_from_slice(&len.to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    while h.len() < NPY_HEADER - 1 {
        h.push(b' ');
    }
    h.push(b'\n');
    h
}

fn create_file(path: &Path) -> io::Result<BufWriter<File>> {
    let f = File::create(path).map_err(|e| path_error(path, e))?;
    Ok(BufWriter::with_capacity(1 << 20, f))
}

impl PointFiles {
    /// Open the partial files and write the headers. `header` holds the
    /// parameter names, then the metric names: one name per value of a row.
    pub fn create(dir: &Path, header: &[String], csv: bool, npy: bool) -> io::Result<PointFiles> {
        create_dir(dir)?;
        let mut files = PointFiles {
            csv: None,
            npy: None,
            columns: header.len(),
            dir: dir.to_path_buf(),
        };
        if csv {
            let path = dir.join("points.csv.partial");
            let mut w = csv::Writer::from_writer(create_file(&path)?);
            w.write_record(header)
                .map_err(|e| path_error(&path, io::Error::other(e)))?;
            files.csv = Some((w, path));
        }
        if npy {
            let path = dir.join("points.npy.partial");
            let mut w = create_file(&path)?;
            w.write_all(&npy_header(0, header.len()))
                .map_err(|e| path_error(&path, e))?;
            // Its columns' names (and units) are in columns.json, which
            // `sweep::outputs::assemble` writes for every run.
            files.npy = Some((w, path, 0));
        }
        Ok(files)
    }

    /// Flush, fix the npy shape, and rename into place. Returns the final paths.
    /// On error the partial files are removed (by `Drop`).
    pub fn finish(mut self) -> io::Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        if let Some((mut w, path)) = self.csv.take() {
            let fin = self.dir.join("points.csv");
            let r = (|| {
                w.flush()?;
                let f = w.into_inner().map_err(|e| e.into_error())?;
                let f = f.into_inner().map_err(|e| e.into_error())?;
                f.sync_all()?;
                fs::rename(&path, &fin)
            })();
            if let Err(e) = r {
                let _ = fs::remove_file(&path);
                return Err(path_error(&fin, e));
            }
            out.push(fin);
        }
        if let Some((w, path, rows)) = self.npy.take() {
            let fin = self.dir.join("points.npy");
            let r = (|| {
                let mut f = w.into_inner().map_err(|e| e.into_error())?;
                f.seek(SeekFrom::Start(0))?;
                f.write_all(&npy_header(rows, self.columns))?;
                f.sync_all()?;
                fs::rename(&path, &fin)
            })();
            if let Err(e) = r {
                let _ = fs::remove_file(&path);
                return Err(path_error(&fin, e));
            }
            out.push(fin);
        }
        Ok(out)
    }
}

impl Drop for PointFiles {
    /// An unfinished writer (an error, or a panic) leaves no partial files.
    fn drop(&mut self) {
        if let Some((_, path)) = self.csv.take() {
            let _ = fs::remove_file(path);
        }
        if let Some((_, path, _)) = self.npy.take() {
            let _ = fs::remove_file(path);
        }
    }
}

impl RecordSink for PointFiles {
    fn write(&mut self, _first: u64, rows: &[f64]) -> io::Result<()> {
        let cols = self.columns.max(1);
        let mut fields: Vec<String> = Vec::with_capacity(cols);
        if let Some((w, path)) = &mut self.csv {
            for row in rows.chunks(cols) {
                fields.clear();
                fields.extend(row.iter().map(|x| {
                    if x.is_nan() {
                        String::new()
                    } else {
                        format!("{x}")
                    }
                }));
                w.write_record(&fields)
                    .map_err(|e| path_error(path, io::Error::other(e)))?;
            }
        }
        if let Some((w, path, n)) = &mut self.npy {
            let mut bytes = Vec::with_capacity(rows.len() * 8);
            for x in rows {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            w.write_all(&bytes).map_err(|e| path_error(path, e))?;
            *n += (rows.len() / cols) as u64;
        }
        Ok(())
    }
}

/// Write `bytes` to `path` atomically (temporary sibling, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// The temporary sibling `write_atomic` writes before renaming: `NAME.tmpPID`.
pub fn temp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp{}", std::process::id()));
    path.with_file_name(name)
}

/// Whether `name` is one of [`temp_path`]'s temporary names.
pub fn is_temp_name(name: &str) -> bool {
    name.rsplit_once(".tmp")
        .is_some_and(|(_, pid)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
}

/// Stream `fill` into a temporary sibling of `path`, sync it, and rename it into
/// place. On any error the temporary file is removed, an existing `path` is left
/// as it was, and the error names `path`.
pub fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>,
) -> io::Result<()> {
    let tmp = temp_path(path);
    let r = (|| {
        let mut w = BufWriter::with_capacity(1 << 20, File::create(&tmp)?);
        fill(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if r.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    r.map_err(|e| path_error(path, e))
}

/// Name of the lock file a run holds in its output directory.
pub const LOCK_NAME: &str = ".ridesweep.lock";

/// An exclusive lock on an output directory for the life of one run
/// (`sweep`, `merge`), so that two runs never write into one directory. It is
/// an advisory `flock` on `DIR/.ridesweep.lock`, which holds the owner's pid;
/// the kernel releases it when the process ends, however it ends, so a
/// killed run never leaves a stale lock. The file is removed when the lock is
/// dropped.
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
    _file: File,
}

/// Why an output directory could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    #[error("{dir} is in use by another ridesweep run (pid {pid}): wait for it to end, or use another --out")]
    Held { dir: String, pid: String },
    #[error("cannot lock {path}: {source}")]
    Io { path: String, source: io::Error },
}

impl DirLock {
    /// Lock `dir` (which must exist), or say which process holds it.
    pub fn acquire(dir: &Path) -> Result<DirLock, LockError> {
        let path = dir.join(LOCK_NAME);
        let io_err = |source| LockError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut file = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_err)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let pid = fs::read_to_string(&path)
                    .ok()
                    .map(|t| t.trim().to_string())
                    .filter(|t| !t.is_empty())
                    .unwrap_or_else(|| "unknown".into());
                return Err(LockError::Held {
                    dir: dir.display().to_string(),
                    pid,
                });
            }
            Err(fs::TryLockError::Error(e)) => return Err(io_err(e)),
        }
        file.set_len(0).map_err(io_err)?;
        file.seek(SeekFrom::Start(0)).map_err(io_err)?;
        writeln!(file, "{}", std::process::id()).map_err(io_err)?;
        file.sync_all().map_err(io_err)?;
        Ok(DirLock { path, _file: file })
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Removed while still held; the lock itself goes with the descriptor.
        let _ = fs::remove_file(&self.path);
    }
}

impl Kinded for LockError {
    /// Another run holding the directory is the user's to resolve (exit 2).
    fn kind(&self) -> ErrorKind {
        match self {
            LockError::Held { .. } => ErrorKind::BadInput,
            LockError::Io { .. } => ErrorKind::Io,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_locked_directory_refuses_a_second_lock_naming_the_pid() {
        let dir = tempfile::tempdir().unwrap();
        let lock = DirLock::acquire(dir.path()).unwrap();
        let e = DirLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        drop(lock);
        assert!(!dir.path().join(LOCK_NAME).exists());
        let _again = DirLock::acquire(dir.path()).unwrap();
    }

    #[test]
    fn atomic_write_refuses_cleanly_and_keeps_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_atomic(&p, b"old").unwrap();
        let e = write_atomic_with(&p, |_| Err(io::Error::other("disk full"))).unwrap_err();
        assert!(e.to_string().contains("a.json"), "{e}");
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
        let e = write_atomic(Path::new("/proc/nonexistent-dir/x"), b"x").unwrap_err();
        assert!(e.to_string().contains("/proc/nonexistent-dir/x"), "{e}");
    }

    #[test]
    fn temp_names_are_recognised() {
        let t = temp_path(Path::new("/d/chunk-0000000001.bin"));
        assert!(is_temp_name(t.file_name().unwrap().to_str().unwrap()));
        assert!(!is_temp_name("chunk-0000000001.bin"));
        assert!(!is_temp_name("x.tmp"));
    }

    #[test]
    fn rows_become_csv_and_npy() {
        let dir = tempfile::tempdir().unwrap();
        let header = vec!["a".to_string(), "b".to_string()];
        let mut f = PointFiles::create(dir.path(), &header, true, true).unwrap();
        f.write(0, &[1.0, f64::NAN, 0.1, -0.0]).unwrap();
        let paths = f.finish().unwrap();
        assert_eq!(paths.len(), 2);
        let csv = fs::read_to_string(dir.path().join("points.csv")).unwrap();
        assert_eq!(csv, "a,b\n1,\n0.1,-0\n");
        let npy = fs::read(dir.path().join("points.npy")).unwrap();
        assert_eq!(npy.len(), NPY_HEADER + 32);
        assert!(String::from_utf8_lossy(&npy[..NPY_HEADER]).contains("(2, 2)"));
    }

    #[test]
    fn an_unfinished_writer_leaves_no_partial_files() {
        let dir = tempfile::tempdir().unwrap();
        let header = vec!["a".to_string()];
        let f = PointFiles::create(dir.path(), &header, true, false).unwrap();
        drop(f);
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
