//! One error type for everything a command can fail on, with its [`ErrorKind`]:
//! the library's layered errors (plan, vehicle, family, run, checkpoint,
//! numeric, robustness, figures) each say which kind they are by implementing
//! [`Kinded`] beside their definition, so that the same failure has the same
//! kind whichever command met it. This file sits below every layer and imports
//! nothing from the crate.
//! The binary maps a kind to an exit code in one function
//! (`cli::exit_code`): 2 bad input, 3 numerical failure, 4 device failure,
//! 130 interrupted, 1 anything else.
use std::fmt;

/// What kind of failure an [`Error`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ErrorKind {
    /// The user's input (a file, an option, a combination of them) is refused;
    /// the message says what to write instead. Found before any work is
    /// stored wherever it can be (plan time, before a checkpoint exists).
    BadInput,
    /// A numerical failure: no convergence, no stabilising solution, an
    /// unstable design where a stable one is required, or a `--verify` that
    /// found the backend disagreeing with the reference beyond tolerance.
    Numerical,
    /// The GPU (or its driver) failed or cannot do what was asked.
    Device,
    /// Ctrl-C: the run stopped early, with the partial outputs written.
    Interrupted,
    /// Reading or writing a file that the user did not name as input.
    Io,
    /// Anything else (a bug: an internal consistency check failed).
    Other,
}

/// An error with its kind. The message is the whole chain (`{:#}` of anyhow).
pub struct Error {
    kind: ErrorKind,
    error: anyhow::Error,
}

impl Error {
    pub fn new(kind: ErrorKind, e: impl Into<anyhow::Error>) -> Error {
        Error {
            kind,
            error: e.into(),
        }
    }
    pub fn bad_input(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::BadInput, e)
    }
    pub fn numerical(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::Numerical, e)
    }
    pub fn device(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::Device, e)
    }
    pub fn io(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::Io, e)
    }
    pub fn other(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::Other, e)
    }
    pub fn interrupted(e: impl Into<anyhow::Error>) -> Error {
        Error::new(ErrorKind::Interrupted, e)
    }
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }
    /// The underlying error (for messages and downcasts).
    pub fn inner(&self) -> &anyhow::Error {
        &self.error
    }
}

impl fmt::Display for Error {
    /// The error and its causes, "a: b: c", leaving out a cause whose text the
    /// message already holds (errors such as "cannot read FILE: {source}").
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut msg = self.error.to_string();
        for cause in self.error.chain().skip(1) {
            let c = cause.to_string();
            if !msg.contains(&c) {
                msg.push_str(": ");
                msg.push_str(&c);
            }
        }
        f.write_str(&msg)
    }
}

impl fmt::Debug for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}: {:#}", self.kind, self.error)
    }
}

/// How each layer's error type says which [`ErrorKind`] it is: implemented next
/// to the type, so that this file imports nothing from the crate and every
/// layer's error converts into an [`Error`] with its kind.
pub trait Kinded: std::error::Error + Send + Sync + 'static {
    fn kind(&self) -> ErrorKind;
}

impl<E: Kinded> From<E> for Error {
    fn from(e: E) -> Error {
        Error::new(e.kind(), e)
    }
}

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Error {
        Error::io(e)
    }
}
