//! A sweep's storage: the checkpoint of completed chunks ([`checkpoint`]), the
//! points files and atomic writes ([`output`]), and the reductions that stand
//! in for the points of a sweep too large to keep ([`reduce`]).
pub mod checkpoint;
pub mod output;
pub mod reduce;
