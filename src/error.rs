//! One error type for everything a command can fail on, with its [`ErrorKind`]:
//! the library's layered errors (plan, vehicle, family, run, checkpoint,
//! analysis, robustness, figures) each say here which kind they are, in one
//! place, so that the same failure has the same kind whichever command met it.
//! The binary maps a kind to an exit code in one function
//! (`cli::exit_code`): 2 bad input, 3 numerical failure, 4 device failure,
//! 130 interrupted, 1 anything else.
use std::fmt;

use crate::analysis::AnalysisError;
use crate::figures::FigureError;
use crate::lti::model::ModelError;
use crate::model::vehicle::VehicleError;
use crate::robust::RobustError;
use crate::sweep::checkpoint::CheckpointError;
use crate::sweep::family::FamilyError;
use crate::sweep::gpu::GpuError;
use crate::sweep::metrics::SweepError;
use crate::sweep::output::LockError;
use crate::sweep::plan::PlanError;
use crate::sweep::run::{ChunkError, RunError};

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

impl SweepError {
    /// A backend refusing its inputs is bad input; a wrong output buffer is ours.
    pub fn kind(&self) -> ErrorKind {
        match self {
            SweepError::OutputSize { .. } => ErrorKind::Other,
            _ => ErrorKind::BadInput,
        }
    }
}

impl GpuError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            GpuError::Input(e) => e.kind(),
            _ => ErrorKind::Device,
        }
    }
}

impl FamilyError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            FamilyError::Design(e) => e.kind(),
            FamilyError::Inconsistent(_) => ErrorKind::Other,
            _ => ErrorKind::BadInput,
        }
    }
}

impl AnalysisError {
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::Numerical
    }
}

impl RunError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            RunError::Sweep(e) => e.kind(),
            RunError::Gpu(e) => e.kind(),
            RunError::Family(e) => e.kind(),
        }
    }
}

impl CheckpointError {
    /// A checkpoint of another plan, or one that cannot be read as one, is the
    /// user's to fix (another `--out`, delete it); failing to read or write it is I/O.
    pub fn kind(&self) -> ErrorKind {
        match self {
            CheckpointError::Io(_) => ErrorKind::Io,
            _ => ErrorKind::BadInput,
        }
    }
}

impl ModelError {
    /// A model file that cannot be read or is wrong is the user's to fix.
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}

impl LockError {
    /// Another run holding the directory is the user's to resolve (exit 2).
    pub fn kind(&self) -> ErrorKind {
        match self {
            LockError::Held { .. } => ErrorKind::BadInput,
            LockError::Io { .. } => ErrorKind::Io,
        }
    }
}

impl ChunkError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            ChunkError::Run(e) => e.kind(),
            ChunkError::Io(_) => ErrorKind::Io,
            ChunkError::Checkpoint(e) => e.kind(),
        }
    }
}

impl VehicleError {
    /// Every vehicle file error is bad input, a missing or unreadable file
    /// included (as for a sweep file: the user named it).
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}

impl PlanError {
    /// Every sweep file error is bad input, a missing file included.
    pub fn kind(&self) -> ErrorKind {
        ErrorKind::BadInput
    }
}

impl FigureError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            FigureError::Io { .. } => ErrorKind::Io,
            _ => ErrorKind::Other,
        }
    }
}

impl RobustError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            RobustError::BadInput(_) => ErrorKind::BadInput,
            RobustError::Family(e) => e.kind(),
            RobustError::NominalUnstable { .. } | RobustError::Optimiser(_) => ErrorKind::Numerical,
            RobustError::Analysis(e) => e.kind(),
            RobustError::Run(e) => e.kind(),
            RobustError::Figure(e) => e.kind(),
        }
    }
}

macro_rules! from_kinded {
    ($($t:ty),*) => {$(
        impl From<$t> for Error {
            fn from(e: $t) -> Error {
                Error::new(e.kind(), e)
            }
        }
    )*};
}

from_kinded!(
    SweepError,
    GpuError,
    FamilyError,
    AnalysisError,
    RunError,
    CheckpointError,
    ChunkError,
    LockError,
    ModelError,
    VehicleError,
    PlanError,
    FigureError,
    RobustError
);

impl From<std::io::Error> for Error {
    fn from(e: std::io::Error) -> Error {
        Error::io(e)
    }
}
