//! How long-running stages report progress without doing terminal I/O themselves: the library
//! calls a `Progress`, the command line decides whether that draws a bar (indicatif, only on a
//! terminal) or nothing.

/// Receives progress from a stage. Implementations must be cheap and thread-safe.
pub trait Progress: Sync {
    /// A new phase of `total` units named `what` begins.
    fn start(&self, _what: &str, _total: u64) {}
    /// `n` more units are done.
    fn advance(&self, _n: u64) {}
    /// The current phase is over.
    fn finish(&self) {}
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {}
