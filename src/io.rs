//! File plumbing shared by every command: atomic writes, strict numeric CSV tables,
//! output-folder locks and the Ctrl-C flag.
//!
//! Every file flumecal writes goes through [`write_atomic`] (a temporary file in the same
//! folder, flushed, then renamed), so a killed run never leaves a half-written file.

use crate::error::{Error, Result};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Name of the lock file that marks an output folder as in use.
pub const LOCK_FILE: &str = ".flumecal.lock";

/// Writes `bytes` to `path` atomically: temporary file, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary(path)?;
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    // errors name the file asked for, not its temporary, and leave no temporary behind
    written.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// Checks that `path` can be written (creating its folder), before long work that ends by
/// writing it; leaves nothing behind.
pub fn check_writable(path: &Path) -> Result<()> {
    if path.is_dir() {
        let e = std::io::Error::other("is a folder, not a file");
        return Err(Error::io(path, e));
    }
    let tmp = temporary(path)?;
    File::create(&tmp).map_err(|e| Error::io(path, e))?;
    fs::remove_file(&tmp).map_err(|e| Error::io(&tmp, e))
}

/// The temporary file beside `path` that [`write_atomic`] writes first (its folder created).
fn temporary(path: &Path) -> Result<PathBuf> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .ok_or_else(|| Error::config("path", format!("{} is not a file path", path.display())))?;
    // unique per writer: process id and a counter, so that two threads (or two processes)
    // writing the same path never share a temporary; the last rename wins, whole
    static WRITER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let writer = WRITER.fetch_add(1, Ordering::Relaxed);
    Ok(dir.join(format!(
        ".{}.{}-{writer}.tmp",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value).expect("plain data serialises");
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Reads a whole text file, naming the path on failure.
pub fn read_text(path: &Path) -> Result<String> {
    fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// A CSV table of numbers read strictly: named columns, every value finite.
#[derive(Debug, Clone)]
pub struct Table {
    /// The file it came from (for error messages of later checks).
    pub file: PathBuf,
    /// Column names in file order.
    pub columns: Vec<String>,
    /// Rows of values, in file order, with their 1-based line numbers.
    pub rows: Vec<(usize, Vec<f64>)>,
}

impl Table {
    /// Index of a column by name, if present.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// `value` from `column` at `line` as a non-negative integer id, or an error naming them.
    pub fn integer_id(&self, line: usize, column: &str, value: f64) -> Result<u32> {
        if value >= 0.0 && value <= u32::MAX as f64 && value.fract() == 0.0 {
            Ok(value as u32)
        } else {
            Err(self.error(
                line,
                column,
                format!("`{value}` is not a non-negative integer id"),
            ))
        }
    }

    /// Error about the value in `row` at `column`.
    pub fn error(&self, line: usize, column: &str, message: impl Into<String>) -> Error {
        Error::input(&self.file, line, column, message)
    }
}

/// Parses CSV text of numbers with a header line.
///
/// `required` columns must all be present; `optional` ones may be; any other column is an
/// error (so a typo in a header is never silently ignored). Lines starting with `#` are
/// comments. A UTF-8 byte-order mark, CRLF line ends and quoted fields are accepted (the
/// `csv` crate splits the records; the checks here are ours). Every value must parse as a
/// finite number. Errors name `file`, the 1-based line and the column.
pub fn parse_table(file: &Path, text: &str, required: &[&str], optional: &[&str]) -> Result<Table> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // comment lines blanked, not removed, so that every record keeps its line number
    let text: String = text
        .split_inclusive('\n')
        .map(|l| {
            if l.trim_start().starts_with('#') {
                "\n"
            } else {
                l
            }
        })
        .collect();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    // the 1-based line of a record: the reader's own line count skips blank lines and its
    // byte position may still stand on the line end before the record
    let bytes = text.as_bytes();
    let line_at = |p: Option<&csv::Position>| {
        p.map_or(0, |p| {
            let mut byte = (p.byte() as usize).min(bytes.len());
            while byte < bytes.len() && matches!(bytes[byte], b'\r' | b'\n') {
                byte += 1;
            }
            bytes[..byte].iter().filter(|&&b| b == b'\n').count() + 1
        })
    };
    // (1-based line, fields) of every record that is not blank
    let mut records = reader.records().filter_map(|r| match r {
        Ok(rec) if rec.iter().all(str::is_empty) => None,
        Ok(rec) => Some(Ok((line_at(rec.position()), rec))),
        Err(e) => Some(Err(Error::input(
            file,
            line_at(e.position()),
            "row",
            format!("not readable as CSV: {e}"),
        ))),
    });
    let (header_line, header) = records.next().transpose()?.ok_or_else(|| {
        Error::input(
            file,
            0,
            "header",
            format!(
                "file is empty; expected a header line `{}`",
                required.join(",")
            ),
        )
    })?;
    // quotes left around a field by a space before them (`a, "b"`) are dropped too
    let clean = |f: &str| f.trim_matches('"').trim().to_string();
    let columns: Vec<String> = header.iter().map(clean).collect();
    if columns.len() == 1 && required.len() > 1 {
        let hint = if columns[0].contains(';') {
            " (found `;`: the delimiter must be a comma)"
        } else if columns[0].contains('\t') {
            " (found tabs: the delimiter must be a comma)"
        } else {
            ""
        };
        return Err(Error::input(
            file,
            header_line,
            "header",
            format!(
                "expected comma-separated columns `{}`, found `{}`{hint}",
                required.join(","),
                columns[0]
            ),
        ));
    }
    for (k, c) in columns.iter().enumerate() {
        if !required.contains(&c.as_str()) && !optional.contains(&c.as_str()) {
            let allowed: Vec<&str> = required.iter().chain(optional).copied().collect();
            return Err(Error::input(
                file,
                header_line,
                if c.is_empty() {
                    format!("column {}", k + 1)
                } else {
                    c.clone()
                },
                format!(
                    "unknown column; allowed columns are `{}`",
                    allowed.join(",")
                ),
            ));
        }
        if columns[..k].contains(c) {
            return Err(Error::input(
                file,
                header_line,
                c.clone(),
                "column appears twice",
            ));
        }
    }
    for r in required {
        if !columns.iter().any(|c| c == r) {
            return Err(Error::input(
                file,
                header_line,
                *r,
                format!(
                    "missing column; the header must name `{}`",
                    required.join(",")
                ),
            ));
        }
    }
    let mut rows = Vec::new();
    for record in records {
        let (line, fields) = record?;
        if fields.len() != columns.len() {
            return Err(Error::input(
                file,
                line,
                "row",
                format!(
                    "{} values where the header has {} columns",
                    fields.len(),
                    columns.len()
                ),
            ));
        }
        let mut values = Vec::with_capacity(fields.len());
        for (f, c) in fields.iter().map(clean).zip(&columns) {
            let v: f64 = f.parse().map_err(|_| {
                Error::input(file, line, c.clone(), format!("`{f}` is not a number"))
            })?;
            if !v.is_finite() {
                return Err(Error::input(
                    file,
                    line,
                    c.clone(),
                    format!("`{f}` is not a finite number"),
                ));
            }
            values.push(v);
        }
        rows.push((line, values));
    }
    Ok(Table {
        file: file.to_path_buf(),
        columns,
        rows,
    })
}

/// Reads and parses a CSV table of numbers (see [`parse_table`]).
pub fn read_table(file: &Path, required: &[&str], optional: &[&str]) -> Result<Table> {
    let text = read_text(file)?;
    parse_table(file, &text, required, optional)
}

/// Formats rows of numbers as CSV text with a header (full round-trip precision).
pub fn format_csv(header: &[&str], rows: impl IntoIterator<Item = Vec<f64>>) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header).expect("in-memory write");
    for r in rows {
        w.write_record(r.iter().map(|v| format!("{v}")))
            .expect("in-memory write");
    }
    String::from_utf8(w.into_inner().expect("in-memory flush")).expect("ASCII CSV")
}

/// An exclusive lock on an output folder, released when dropped (or when the process dies).
#[derive(Debug)]
pub struct DirLock {
    _file: File,
}

impl DirLock {
    /// Takes the folder's lock, creating the folder; fails with [`Error::Locked`] if held.
    pub fn acquire(dir: &Path) -> Result<Self> {
        use fs4::fs_std::FileExt;
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let path = dir.join(LOCK_FILE);
        let file = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock_exclusive() {
            Ok(true) => Ok(DirLock { _file: file }),
            Ok(false) => Err(Error::Locked {
                dir: dir.to_path_buf(),
            }),
            Err(e) => Err(Error::io(&path, e)),
        }
    }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs a Ctrl-C handler that sets the interrupt flag (idempotent).
pub fn install_interrupt_handler() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::SeqCst));
    });
}

/// True once the user has pressed Ctrl-C.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {

    #[test]
    fn threads_writing_one_path_each_leave_a_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shared.txt");
        std::thread::scope(|s| {
            for t in 0..8u8 {
                let path = &path;
                s.spawn(move || {
                    let body = vec![b'a' + t; 100_000];
                    for _ in 0..20 {
                        write_atomic(path, &body).unwrap();
                    }
                });
            }
        });
        let text = std::fs::read(&path).unwrap();
        assert_eq!(text.len(), 100_000);
        assert!(text.iter().all(|&b| b == text[0]), "a mixed file");
        // no temporary left behind
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    use super::*;

    fn parse(text: &str) -> Result<Table> {
        parse_table(Path::new("t.csv"), text, &["t", "area_ratio"], &[])
    }

    #[test]
    fn reads_bom_crlf_and_comments() {
        let t = parse("\u{feff}# c\r\nt,area_ratio\r\n0,1\r\n0.1,0.9\r\n").unwrap();
        assert_eq!(t.rows.len(), 2);
        assert_eq!(t.rows[1], (4, vec![0.1, 0.9]));
    }

    #[test]
    fn lines_are_counted_past_blank_lines_comments_and_quotes() {
        // quoted header names, a blank line, a whitespace-only line and a comment (with a
        // quote and commas in it) between the rows: each row keeps its line in the file
        let text = "\"t\", \"area_ratio\"\n0,1\n\n   \n# note: \"x, y\n0.1 , 0.9\n\n0.2,oops\n";
        let e = parse(text).unwrap_err().to_string();
        assert!(
            e.contains("t.csv:8") && e.contains("area_ratio") && e.contains("oops"),
            "{e}"
        );
        let t = parse(&text.replace("oops", "0.8")).unwrap();
        let lines: Vec<usize> = t.rows.iter().map(|r| r.0).collect();
        assert_eq!(lines, [2, 6, 8]);
        assert_eq!(t.rows[1].1, [0.1, 0.9]);
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse("t,area_ratio\n0,1\n0.1,abc\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.csv:3") && e.contains("area_ratio"), "{e}");
        let e = parse("t;area_ratio\n0;1\n").unwrap_err().to_string();
        assert!(e.contains("delimiter"), "{e}");
        let e = parse("t,area_ratio,x\n0,1,2\n").unwrap_err().to_string();
        assert!(e.contains("`x`") && e.contains("unknown column"), "{e}");
        let e = parse("t,area_ratio\n0,NaN\n").unwrap_err().to_string();
        assert!(e.contains("finite"), "{e}");
        let e = parse("").unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
        let e = parse("t,area_ratio\n0,1,3\n").unwrap_err().to_string();
        assert!(e.contains(":2") && e.contains("3 values"), "{e}");
    }

    #[test]
    fn atomic_write_replaces_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "two");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn second_lock_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let _a = DirLock::acquire(dir.path()).unwrap();
        assert!(matches!(
            DirLock::acquire(dir.path()),
            Err(Error::Locked { .. })
        ));
    }
}
