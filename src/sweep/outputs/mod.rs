//! What a finished sweep writes and says: the final files from stored chunks
//! ([`assemble`]), `summary.json` and the `--verify` comparison ([`summary`]),
//! and the maps ([`maps`]).
pub mod assemble;
pub mod maps;
pub mod summary;
