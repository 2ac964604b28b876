//! Learning algorithms, one file each, on shared network pieces.

pub mod masac;
pub mod nets;
