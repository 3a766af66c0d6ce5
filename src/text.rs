//! Text from files and paths as it reaches a terminal or a message: control characters escaped
//! (no terminal escape injection), and paths shortened (a path read from a file may be huge).

use std::path::Path;

/// A path as printed in a message: control characters escaped (no terminal escape injection)
/// and shortened to at most 200 characters (a path read from a file may be huge).
pub fn shown(path: &Path) -> String {
    shown_str(&path.to_string_lossy())
}

/// `shown` for text that came from a file.
pub fn shown_str(text: &str) -> String {
    const MAX: usize = 200;
    let mut out = String::new();
    for (count, c) in text.chars().enumerate() {
        if count == MAX {
            out.push_str("...");
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// `text` with its control characters escaped (tabs kept), however long: what reaches a
/// terminal from a file is never an escape sequence.
pub fn escaped(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() && c != '\t' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn messages_escape_control_characters_and_stay_short() {
        assert_eq!(shown_str("a\x1b[31mb"), "a\\u{1b}[31mb");
        let long = "x".repeat(10_000);
        assert!(shown_str(&long).len() < 210);
    }

    #[test]
    fn escaped_keeps_tabs_and_length() {
        let long = "\x1b".repeat(300);
        assert_eq!(escaped("a\tb\n"), "a\tb\\n");
        assert_eq!(escaped(&long).len(), 300 * "\\u{1b}".len());
    }
}
