//! The library's error type: every failure names what to fix.

use std::path::PathBuf;

/// Everything that can go wrong in flumecal, grouped by what the user should do about it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A value in an input file is wrong: the file, the 1-based line and the field are named.
    #[error("{}{}: field `{field}`: {message}", file.display(), at_line(*line))]
    Input {
        /// The file that holds the bad value.
        file: PathBuf,
        /// 1-based line number in that file (0 when the file as a whole is at fault).
        line: usize,
        /// Column or key name.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },
    /// A configuration value (command line or an assembled config) is out of range or inconsistent.
    #[error("invalid setting `{field}`: {message}")]
    Config {
        /// The setting's name as the user writes it.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },
    /// The simulation became unphysical; the time, the sphere and the usual remedy are given.
    #[error("numerical failure at t = {time:.6} s{}: {what}. {advice}", sphere.map(|s| format!(" (sphere {s})")).unwrap_or_default())]
    Numerical {
        /// Simulated time of the failure (s).
        time: f64,
        /// Index of the offending sphere, when there is one.
        sphere: Option<usize>,
        /// What failed.
        what: String,
        /// What to change.
        advice: String,
    },
    /// The user interrupted the run (Ctrl-C); finished work is on disk.
    #[error("interrupted; finished work is saved, run the same command again to resume")]
    Interrupted,
    /// Another process holds the output folder.
    #[error("{}: another flumecal process is using this output folder (lock file {}); wait for it to finish or choose another --out", dir.display(), dir.join(crate::io::LOCK_FILE).display())]
    Locked {
        /// The output folder.
        dir: PathBuf,
    },
    /// An operating-system I/O error on a named path.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path being read or written.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
}

/// `:line` of a message, nothing for line 0 (the file as a whole).
fn at_line(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(":{line}")
    }
}

/// Result alias used throughout the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Process exit codes, documented in docs/guide.md ("Exit codes").
pub mod exit_code {
    /// Success.
    pub const OK: u8 = 0;
    /// Bad input: a file, a setting or a command-line value (fix the input).
    pub const BAD_INPUT: u8 = 2;
    /// Numerical failure in the simulation (usually: reduce the time step).
    pub const NUMERICAL: u8 = 3;
    /// I/O failure or a locked output folder.
    pub const IO: u8 = 4;
    /// Interrupted by the user (Ctrl-C); rerun the command to resume.
    pub const INTERRUPTED: u8 = 130;
}

impl Error {
    /// Shorthand for an [`Error::Input`].
    pub fn input(
        file: impl Into<PathBuf>,
        line: usize,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Input {
            file: file.into(),
            line,
            field: field.into(),
            message: message.into(),
        }
    }

    /// Shorthand for an [`Error::Config`].
    pub fn config(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Config {
            field: field.into(),
            message: message.into(),
        }
    }

    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// The process exit code for this error (see [`exit_code`]).
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Input { .. } | Error::Config { .. } => exit_code::BAD_INPUT,
            Error::Numerical { .. } => exit_code::NUMERICAL,
            Error::Interrupted => exit_code::INTERRUPTED,
            Error::Locked { .. } | Error::Io { .. } => exit_code::IO,
        }
    }
}
