//! What this vtex is: the version recorded in build states, cache keys, exports and emitted
//! ninja files.

/// The version a step's key covers, with the git commit vtex was built from: a new vtex
/// rebuilds everything. (Uncommitted edits to vtex itself are not seen.)
pub const VERSION: &str = concat!("vtex ", env!("CARGO_PKG_VERSION"), " ", env!("VTEX_COMMIT"));
