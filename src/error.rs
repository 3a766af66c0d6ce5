//! The one error type of the library: a message already worded for the user, and the exit code
//! class it belongs to. Every failure that a file or a flag can cause becomes an `Error::Input`
//! naming the file and, where known, the place in it; nothing that comes from outside may panic.

use std::fmt;
use std::path::Path;

/// What went wrong, classed by the exit code the command line gives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Error {
    /// Bad input or bad usage: exit code 2. Nothing was written.
    Input(String),
    /// Anything else (an output that could not be written, an internal limit): exit code 1.
    Failure(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An input error at `path` (and `place`, such as `12` for a line or `offset 0x40`).
    pub fn input(path: &Path, place: Option<&str>, why: impl fmt::Display) -> Error {
        match place {
            Some(place) => Error::Input(format!("{}:{}: {}", crate::text::shown(path), place, why)),
            None => Error::Input(format!("{}: {}", crate::text::shown(path), why)),
        }
    }

    /// A usage error (a flag with a bad value), exit code 2.
    pub fn usage(why: impl fmt::Display) -> Error {
        Error::Input(why.to_string())
    }

    /// A failure unrelated to bad input, exit code 1.
    pub fn failure(why: impl fmt::Display) -> Error {
        Error::Failure(why.to_string())
    }

    /// The process exit code for this error (see `vtex --help`).
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Input(_) => 2,
            Error::Failure(_) => 1,
        }
    }

    pub fn message(&self) -> &str {
        match self {
            Error::Input(m) | Error::Failure(m) => m,
        }
    }
}

/// A TOML syntax or type error in `text` (the file `path`) as one input error: the line of its
/// span, the message's lines joined.
pub fn toml_error(path: &Path, text: &str, e: &toml::de::Error) -> Error {
    let place = e.span().map(|s| {
        let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
        line.to_string()
    });
    let why: Vec<&str> = e
        .message()
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    Error::input(path, place.as_deref(), why.join(": "))
}

/// The line of the `index`-th `[[name]]` table (or of `[name]` when `index` is `None`) in a
/// TOML text, for semantic errors found after deserialisation; `None` where the table is
/// written inline.
pub fn toml_table_line(text: &str, name: &str, index: Option<usize>) -> Option<usize> {
    let header = match index {
        Some(_) => format!("[[{name}]]"),
        None => format!("[{name}]"),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.trim().replace(' ', "") == header)
        .nth(index.unwrap_or(0))
        .map(|(i, _)| i + 1)
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.message())
    }
}

impl std::error::Error for Error {}
