//! A sweep's result rows and the JSON-lines file they are appended to as cells finish.
//!
//! One row a line, each written whole and flushed as its cell finishes, in whatever order
//! the cells finish. Reading keeps every complete (newline-terminated) line; a last line
//! without its newline is what a stopped process leaves behind: it is dropped (and cut off
//! the file before anything is appended), and its cell runs again. A complete line that is
//! not a row is an error naming the file and line: nothing is silently lost.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use smcd_core::{Error, Result};

use super::param::{Cell, Value};
use super::protocols::{Metrics, Protocol};

/// What a cell produced: the fields two runs of the same sweep agree on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    /// The protocol.
    pub protocol: Protocol,
    /// Every parameter of the cell (swept or default).
    pub params: BTreeMap<String, Value>,
    /// The seed it ran under.
    pub seed: u64,
    /// Its metrics (empty if it failed).
    pub metrics: Metrics,
    /// Why it failed, if it did (a run that diverged, say); a failed cell is not retried.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

impl CellResult {
    /// What identifies the cell: protocol, parameters and seed, as canonical JSON.
    pub fn key(&self) -> String {
        cell_key(self.protocol, &self.params, self.seed)
    }
}

/// The identity of the cell `params` of `protocol` under `seed`, as canonical JSON.
pub(crate) fn cell_key(protocol: Protocol, params: &BTreeMap<String, Value>, seed: u64) -> String {
    serde_json::to_string(&(protocol, params, seed)).expect("a key serialises")
}

/// The key of `cell` of `protocol` under `seed`.
pub(crate) fn key_of(protocol: Protocol, cell: &Cell, seed: u64) -> String {
    cell_key(protocol, &cell.params, seed)
}

/// One line of `sweep.jsonl`: the cell's result and how long it took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// The result.
    #[serde(flatten)]
    pub result: CellResult,
    /// Wall time of the cell in seconds (not compared: it depends on the machine and its
    /// load).
    pub wall_s: f64,
}

/// The complete rows of a rows file.
#[derive(Debug, Clone, Default)]
pub struct RowsFile {
    /// The rows, in file order.
    pub rows: Vec<SweepRow>,
    /// Bytes of the complete lines (where the next row goes).
    pub complete_len: u64,
    /// Whether a partial last line followed them.
    pub partial_line: bool,
}

fn io_error(path: &Path, source: std::io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Read the rows of `path` (none if it does not exist).
///
/// # Errors
/// [`Error::Io`] if it cannot be read; [`Error::InvalidArgument`] (`sweep_rows`) naming
/// the line if a complete line is not a row.
pub fn read_rows(path: &Path) -> Result<RowsFile> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(RowsFile::default()),
        Err(e) => return Err(io_error(path, e)),
    };
    let complete_len = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let mut rows = Vec::new();
    for (n, line) in bytes[..complete_len].split(|&b| b == b'\n').enumerate() {
        if line.iter().all(u8::is_ascii_whitespace) {
            continue;
        }
        let row = serde_json::from_slice::<SweepRow>(line).map_err(|e| Error::InvalidArgument {
            name: "sweep_rows",
            reason: format!("{} line {}: not a sweep row ({e})", path.display(), n + 1),
        })?;
        rows.push(row);
    }
    Ok(RowsFile {
        rows,
        complete_len: complete_len as u64,
        partial_line: complete_len < bytes.len(),
    })
}

/// Appends rows to a rows file, one whole line per row, from any thread.
#[derive(Debug)]
pub struct RowWriter {
    path: PathBuf,
    file: Mutex<File>,
}

impl RowWriter {
    /// Open `path` for appending, creating it if needed. A partial last line (see the
    /// module docs) is cut off first, so the next row starts a line of its own.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn open(path: &Path) -> Result<Self> {
        let complete_len = match std::fs::read(path) {
            Ok(bytes) => bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1) as u64,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
            Err(e) => return Err(io_error(path, e)),
        };
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| io_error(path, e))?;
        let len = file.metadata().map_err(|e| io_error(path, e))?.len();
        if len > complete_len {
            file.set_len(complete_len).map_err(|e| io_error(path, e))?;
        }
        Ok(RowWriter {
            path: path.to_path_buf(),
            file: Mutex::new(file),
        })
    }

    /// Append `row` as one line and flush it to the operating system.
    ///
    /// # Errors
    /// [`Error::Io`].
    pub fn append(&self, row: &SweepRow) -> Result<()> {
        let mut line = serde_json::to_string(row).expect("a row serialises");
        line.push('\n');
        let mut file = self
            .file
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        file.write_all(line.as_bytes())
            .and_then(|()| file.flush())
            .map_err(|e| io_error(&self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(latent: i64, mse: f64) -> SweepRow {
        SweepRow {
            result: CellResult {
                protocol: Protocol::Train,
                params: BTreeMap::from([
                    ("latent".to_string(), Value::Int(latent)),
                    ("lr".to_string(), Value::Float(1e-3)),
                    ("training".to_string(), Value::Text("multitask".into())),
                ]),
                seed: 0,
                metrics: Metrics::from([("heldout_mse".to_string(), mse)]),
                error: None,
            },
            wall_s: 0.25,
        }
    }

    #[test]
    fn rows_append_read_back_and_a_partial_last_line_is_cut_off() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sweep.jsonl");
        assert!(read_rows(&path).unwrap().rows.is_empty());
        let w = RowWriter::open(&path).unwrap();
        w.append(&row(8, 0.5)).unwrap();
        w.append(&row(16, 0.25)).unwrap();
        drop(w);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 2);
        assert!(text.starts_with(r#"{"protocol":"train","params":{"latent":8,"lr":0.001,"training":"multitask"},"seed":0,"metrics":{"heldout_mse":0.5},"wall_s":0.25}"#), "{text}");
        // A stopped writer leaves half a line.
        let full = std::fs::read(&path).unwrap();
        let second = text.lines().next().unwrap().len() + 1;
        std::fs::write(&path, &full[..second + 20]).unwrap();
        let read = read_rows(&path).unwrap();
        assert_eq!(read.rows, [row(8, 0.5)]);
        assert!(read.partial_line);
        assert_eq!(read.complete_len, second as u64);
        let w = RowWriter::open(&path).unwrap();
        w.append(&row(32, 0.125)).unwrap();
        let read = read_rows(&path).unwrap();
        assert_eq!(read.rows, [row(8, 0.5), row(32, 0.125)]);
        assert!(!read.partial_line);
    }

    #[test]
    fn a_complete_line_that_is_not_a_row_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sweep.jsonl");
        let good = serde_json::to_string(&row(8, 0.5)).unwrap();
        std::fs::write(&path, format!("{good}\n{{\"protocol\": \"train\"}}\n")).unwrap();
        let e = read_rows(&path).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!(
                "invalid argument sweep_rows: {} line 2: not a sweep row (missing field",
                path.display()
            )),
            "{e}"
        );
    }

    /// Rows are resumed from the file and compared with fresh ones bit for bit, so every
    /// f64 must read back exactly (serde_json's `float_roundtrip`).
    #[test]
    fn metrics_read_back_bit_for_bit() {
        let mut r = row(8, 1.6530725354753641);
        let mut x = 0.1f64;
        for i in 0..200 {
            x = (x * 3.7 + 0.123_456_789).fract() * 10f64.powi(i % 9 - 4);
            r.result.metrics.insert(format!("m{i}"), x);
        }
        let back: SweepRow = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        for (k, v) in &r.result.metrics {
            assert_eq!(back.result.metrics[k].to_bits(), v.to_bits(), "{k}");
        }
        assert_eq!(back, r);
    }

    #[test]
    fn results_compare_without_wall_time_and_keys_name_the_cell() {
        let (a, mut b) = (row(8, 0.5), row(8, 0.5));
        b.wall_s = 9.0;
        assert_eq!(a.result, b.result);
        assert_ne!(a, b);
        assert_eq!(a.result.key(), b.result.key());
        assert_ne!(a.result.key(), row(16, 0.5).result.key());
        let mut other_seed = row(8, 0.5);
        other_seed.result.seed = 1;
        assert_ne!(a.result.key(), other_seed.result.key());
    }
}
