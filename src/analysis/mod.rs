//! The report's analyses on the CPU in f64: modes, Lyapunov rms, spectra,
//! one-third-octave bands, ISO 2631 criteria, time histories.
pub mod iso2631;
pub mod modes;
pub mod octave;
pub mod spectra;
pub mod transient;
