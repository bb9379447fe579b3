//! A sweep's files: `points.csv` (and/or `points.npy` with `columns.json`)
//! streamed chunk by chunk, `summary.json`, and the maps (PNG + CSV).
//!
//! Records are streamed to `*.partial` files that are renamed into place only
//! when the run ends (completed or interrupted by Ctrl-C), so a reader never sees
//! a half-written file under the final name. In the CSV an absent metric (NaN:
//! the ride metrics of an unstable or unconverged point, `min_damping` without
//! oscillatory modes) is an empty field; in the npy file it is NaN.
use std::fs::{self, File};
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use super::run::RecordSink;

/// Writes `points.csv` and/or `points.npy` under `dir`.
pub struct PointFiles {
    csv: Option<(csv::Writer<BufWriter<File>>, PathBuf)>,
    npy: Option<(BufWriter<File>, PathBuf, u64)>,
    columns: usize,
    n_params: usize,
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

impl PointFiles {
    /// Open the partial files and write the headers.
    /// `header` holds the `n_params` parameter names, then the metric names.
    pub fn create(
        dir: &Path,
        header: &[String],
        n_params: usize,
        csv: bool,
        npy: bool,
    ) -> std::io::Result<PointFiles> {
        fs::create_dir_all(dir)?;
        let mut files = PointFiles {
            csv: None,
            npy: None,
            columns: header.len(),
            n_params,
            dir: dir.to_path_buf(),
        };
        if csv {
            let path = dir.join("points.csv.partial");
            let mut w =
                csv::Writer::from_writer(BufWriter::with_capacity(1 << 20, File::create(&path)?));
            w.write_record(header).map_err(std::io::Error::other)?;
            files.csv = Some((w, path));
        }
        if npy {
            let path = dir.join("points.npy.partial");
            let mut w = BufWriter::with_capacity(1 << 20, File::create(&path)?);
            w.write_all(&npy_header(0, header.len()))?;
            files.npy = Some((w, path, 0));
            write_atomic(
                &dir.join("columns.json"),
                serde_json::to_string_pretty(header)?.as_bytes(),
            )?;
        }
        Ok(files)
    }

    /// Flush, fix the npy shape, and rename into place. Returns the final paths.
    pub fn finish(self) -> std::io::Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        if let Some((mut w, path)) = self.csv {
            w.flush()?;
            drop(w);
            let fin = self.dir.join("points.csv");
            fs::rename(&path, &fin)?;
            out.push(fin);
        }
        if let Some((w, path, rows)) = self.npy {
            let mut f = w.into_inner().map_err(|e| e.into_error())?;
            f.seek(SeekFrom::Start(0))?;
            f.write_all(&npy_header(rows, self.columns))?;
            f.sync_all()?;
            let fin = self.dir.join("points.npy");
            fs::rename(&path, &fin)?;
            out.push(fin);
        }
        Ok(out)
    }
}

impl RecordSink for PointFiles {
    fn write(&mut self, _first: u64, params: &[f64], records: &[f64]) -> std::io::Result<()> {
        let stride = self.columns - self.n_params;
        let rows = if stride == 0 {
            0
        } else {
            records.len() / stride
        };
        let mut fields: Vec<String> = Vec::with_capacity(self.columns);
        for j in 0..rows {
            let p = &params[j * self.n_params..(j + 1) * self.n_params];
            let r = &records[j * stride..(j + 1) * stride];
            if let Some((w, _)) = &mut self.csv {
                fields.clear();
                fields.extend(p.iter().chain(r).map(|x| {
                    if x.is_nan() {
                        String::new()
                    } else {
                        format!("{x}")
                    }
                }));
                w.write_record(&fields).map_err(std::io::Error::other)?;
            }
            if let Some((w, _, n)) = &mut self.npy {
                for x in p.iter().chain(r) {
                    w.write_all(&x.to_le_bytes())?;
                }
                *n += 1;
            }
        }
        Ok(())
    }
}

/// Write `bytes` to `path` atomically (temporary sibling, then rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp{}",
        path.extension().and_then(|e| e.to_str()).unwrap_or(""),
        std::process::id()
    ));
    let r = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if r.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    r
}
