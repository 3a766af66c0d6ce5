//! A shared build cache over HTTP, in the protocol of Bazel's remote cache (`formats/build.md`):
//! `GET`/`PUT {url}/ac/{key}` holds a step's result — an `ActionResult` protocol buffer whose
//! output files name their paths (relative to the build's output folder) and SHA-256 digests —
//! and `GET`/`PUT {url}/cas/{sha256}` the bytes of each output. bazel-remote and nginx with
//! WebDAV `PUT` both serve it.
//!
//! Nothing from the cache is trusted: every blob's digest and size are checked before anything
//! is installed, a step's cached entry is used only when the files it read last time (beyond
//! its key's inputs) still hash the same, and any failure — unreachable server, HTTP error, bad
//! digest — is reported and the step runs locally. After the first connection failure, timeout
//! or broken answer the cache is left alone for the rest of the build (no timeout per step
//! against a dead or hostile server). Every request has a total deadline (`--cache-timeout`,
//! 10 s by default), and no answer is read past the size its entry declares.

use sha2::{Digest, Sha256};
use std::io::Read;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// The largest blob downloaded.
pub const MAX_BLOB: u64 = 4 << 30;
/// The largest entry (`ac/`) downloaded: a step's record and the files it read.
pub const MAX_ENTRY: u64 = 16 << 20;
/// The default total deadline of one request, connection to last byte.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(10);

/// One output of a cached step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputFile {
    /// Relative to the build's output folder, `/`-separated.
    pub path: String,
    pub sha256: String,
    pub size: u64,
}

/// A cached step result.
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub outputs: Vec<OutputFile>,
    /// vtex's own record: the step's summary line and statistics, and the files it read
    /// (relative to the manifest's folder) with their BLAKE3 hashes. Stored as the action's
    /// `stdout_raw`.
    pub meta: serde_json::Value,
}

/// A cache server, and what the build did with it.
pub struct Cache {
    base: String,
    agent: ureq::Agent,
    down: AtomicBool,
    pub hits: AtomicU64,
    pub uploads: AtomicU64,
    pub errors: AtomicU64,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

impl Cache {
    /// A cache at `url` (`http://host:port[/prefix]`), each request bounded by `deadline` from
    /// its connection to its last byte.
    pub fn new(url: &str, deadline: Duration) -> std::result::Result<Cache, String> {
        let base = url.trim_end_matches('/').to_string();
        if !base.starts_with("http://") || base.len() <= "http://".len() {
            return Err(format!(
                "cache URL {:?}: expected http://HOST[:PORT][/PREFIX]",
                crate::text::shown_str(url)
            ));
        }
        // ureq's `timeout` is the whole request's: connection, headers and body.
        let agent = ureq::AgentBuilder::new()
            .timeout_connect(deadline.min(Duration::from_secs(3)))
            .timeout(deadline)
            .build();
        Ok(Cache {
            base,
            agent,
            down: AtomicBool::new(false),
            hits: AtomicU64::new(0),
            uploads: AtomicU64::new(0),
            errors: AtomicU64::new(0),
        })
    }

    pub fn url(&self) -> &str {
        &self.base
    }

    /// Whether a connection failed earlier in this build.
    pub fn is_down(&self) -> bool {
        self.down.load(Ordering::Relaxed)
    }

    /// Count an error; a transport error (no answer) marks the server down.
    fn failed(&self, e: ureq::Error, what: &str) -> String {
        self.errors.fetch_add(1, Ordering::Relaxed);
        match e {
            ureq::Error::Status(code, _) => format!("cache {what}: HTTP {code}"),
            ureq::Error::Transport(t) => {
                self.down.store(true, Ordering::Relaxed);
                format!("cache {what}: {t} (the cache is not used for the rest of this build)")
            }
        }
    }

    /// A failure that turns the cache off for the rest of the build: no answer, a timeout, an
    /// answer cut short or longer than it may be.
    fn broken(&self, why: String) -> String {
        self.errors.fetch_add(1, Ordering::Relaxed);
        self.down.store(true, Ordering::Relaxed);
        format!("{why} (the cache is not used for the rest of this build)")
    }

    /// `GET` a resource of at most `limit` bytes: `Ok(None)` when the server does not have it.
    fn get(&self, path: &str, limit: u64) -> std::result::Result<Option<Vec<u8>>, String> {
        if self.is_down() {
            return Err("cache is down".into());
        }
        let url = format!("{}/{path}", self.base);
        match self.agent.get(&url).call() {
            Ok(resp) => {
                let declared = resp
                    .header("Content-Length")
                    .and_then(|v| v.trim().parse::<u64>().ok());
                if let Some(n) = declared.filter(|&n| n > limit) {
                    return Err(self.broken(format!(
                        "cache GET {path}: the server announces {n} bytes, more than the {limit} expected"
                    )));
                }
                let mut buf = Vec::new();
                if let Err(e) = resp.into_reader().take(limit + 1).read_to_end(&mut buf) {
                    return Err(self.broken(format!("cache GET {path}: {e}")));
                }
                if buf.len() as u64 > limit {
                    return Err(self.broken(format!(
                        "cache GET {path}: more than the {limit} bytes expected"
                    )));
                }
                Ok(Some(buf))
            }
            Err(ureq::Error::Status(404, _)) => Ok(None),
            Err(e) => Err(self.failed(e, &format!("GET {path}"))),
        }
    }

    fn put(&self, path: &str, bytes: &[u8]) -> std::result::Result<(), String> {
        if self.is_down() {
            return Err("cache is down".into());
        }
        let url = format!("{}/{path}", self.base);
        self.agent
            .put(&url)
            .set("Content-Type", "application/octet-stream")
            .send_bytes(bytes)
            .map(|_| ())
            .map_err(|e| self.failed(e, &format!("PUT {path}")))
    }

    /// The entry stored for `key`, if any.
    pub fn lookup(&self, key: &str) -> std::result::Result<Option<Entry>, String> {
        match self.get(&format!("ac/{key}"), MAX_ENTRY)? {
            None => Ok(None),
            Some(bytes) => proto::decode(&bytes).map(Some).map_err(|e| {
                self.errors.fetch_add(1, Ordering::Relaxed);
                format!("cache entry ac/{key}: {e}")
            }),
        }
    }

    /// The bytes of one output, checked against its digest and size.
    pub fn fetch(&self, f: &OutputFile) -> std::result::Result<Vec<u8>, String> {
        let bytes = self
            .get(&format!("cas/{}", f.sha256), f.size.min(MAX_BLOB))?
            .ok_or_else(|| format!("cache blob cas/{} is missing", f.sha256))?;
        let got = sha256_hex(&bytes);
        if got != f.sha256 || bytes.len() as u64 != f.size {
            self.errors.fetch_add(1, Ordering::Relaxed);
            return Err(format!(
                "cache blob cas/{} for {} does not match its digest ({} bytes hashing to {got}); ignored",
                f.sha256,
                f.path,
                bytes.len()
            ));
        }
        Ok(bytes)
    }

    /// Upload a step's outputs (`(path, bytes)`), then its entry.
    pub fn store(
        &self,
        key: &str,
        files: &[(String, Vec<u8>)],
        meta: serde_json::Value,
    ) -> std::result::Result<(), String> {
        let mut outputs = Vec::with_capacity(files.len());
        for (path, bytes) in files {
            let sha = sha256_hex(bytes);
            self.put(&format!("cas/{sha}"), bytes)?;
            outputs.push(OutputFile {
                path: path.clone(),
                sha256: sha,
                size: bytes.len() as u64,
            });
        }
        self.put(
            &format!("ac/{key}"),
            &proto::encode(&Entry { outputs, meta }),
        )?;
        self.uploads.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }
}

/// The `ActionResult` message of the Remote Execution API, as much of it as a cache entry
/// needs: `output_files` (2) of `OutputFile` {`path` (1), `digest` (2) {`hash` (1),
/// `size_bytes` (2)}}, `exit_code` (4, 0 so not written) and `stdout_raw` (5). Unknown fields
/// are skipped when reading.
pub mod proto {
    use super::{Entry, OutputFile};

    fn varint(out: &mut Vec<u8>, mut v: u64) {
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }

    fn bytes_field(out: &mut Vec<u8>, field: u64, bytes: &[u8]) {
        varint(out, (field << 3) | 2);
        varint(out, bytes.len() as u64);
        out.extend_from_slice(bytes);
    }

    pub fn encode(e: &Entry) -> Vec<u8> {
        let mut out = Vec::new();
        for f in &e.outputs {
            let mut digest = Vec::new();
            bytes_field(&mut digest, 1, f.sha256.as_bytes());
            varint(&mut digest, 2 << 3);
            varint(&mut digest, f.size);
            let mut file = Vec::new();
            bytes_field(&mut file, 1, f.path.as_bytes());
            bytes_field(&mut file, 2, &digest);
            bytes_field(&mut out, 2, &file);
        }
        bytes_field(&mut out, 5, e.meta.to_string().as_bytes());
        out
    }

    /// A field: its number and either a varint or a byte slice.
    enum Value<'a> {
        Int(u64),
        Bytes(&'a [u8]),
    }

    fn fields(mut b: &[u8]) -> Result<Vec<(u64, Value<'_>)>, String> {
        fn read_varint(b: &mut &[u8]) -> Result<u64, String> {
            let mut v = 0u64;
            for shift in (0..64).step_by(7) {
                let (&byte, rest) = b.split_first().ok_or("truncated varint")?;
                *b = rest;
                v |= ((byte & 0x7f) as u64) << shift;
                if byte < 0x80 {
                    return Ok(v);
                }
            }
            Err("varint longer than 10 bytes".into())
        }
        let mut out = Vec::new();
        while !b.is_empty() {
            let tag = read_varint(&mut b)?;
            let (field, wire) = (tag >> 3, tag & 7);
            match wire {
                0 => out.push((field, Value::Int(read_varint(&mut b)?))),
                1 | 5 => {
                    let n = if wire == 1 { 8 } else { 4 };
                    if b.len() < n {
                        return Err("truncated fixed field".into());
                    }
                    b = &b[n..];
                }
                2 => {
                    let n = read_varint(&mut b)?;
                    if n > b.len() as u64 {
                        return Err("a field runs past the end".into());
                    }
                    let (v, rest) = b.split_at(n as usize);
                    out.push((field, Value::Bytes(v)));
                    b = rest;
                }
                w => return Err(format!("unknown wire type {w}")),
            }
        }
        Ok(out)
    }

    fn text(v: &[u8], what: &str) -> Result<String, String> {
        String::from_utf8(v.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    pub fn decode(b: &[u8]) -> Result<Entry, String> {
        let mut outputs = Vec::new();
        let mut meta = serde_json::Value::Null;
        for (field, v) in fields(b)? {
            match (field, v) {
                (2, Value::Bytes(file)) => {
                    let mut f = OutputFile {
                        path: String::new(),
                        sha256: String::new(),
                        size: 0,
                    };
                    for (field, v) in fields(file)? {
                        match (field, v) {
                            (1, Value::Bytes(p)) => f.path = text(p, "an output path")?,
                            (2, Value::Bytes(d)) => {
                                for (field, v) in fields(d)? {
                                    match (field, v) {
                                        (1, Value::Bytes(h)) => f.sha256 = text(h, "a digest")?,
                                        (2, Value::Int(n)) => f.size = n,
                                        _ => {}
                                    }
                                }
                            }
                            _ => {}
                        }
                    }
                    let hex = f.sha256.len() == 64
                        && f.sha256
                            .bytes()
                            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase());
                    if !hex {
                        return Err(format!("output {:?} has no SHA-256 digest", f.path));
                    }
                    outputs.push(f);
                }
                (5, Value::Bytes(raw)) => {
                    meta = serde_json::from_slice(raw)
                        .map_err(|e| format!("its vtex record is not JSON: {e}"))?;
                }
                _ => {}
            }
        }
        Ok(Entry { outputs, meta })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_results_round_trip_and_hostile_ones_are_refused() {
        let e = Entry {
            outputs: vec![
                OutputFile {
                    path: "out/lawn.vtex".into(),
                    sha256: sha256_hex(b"abc"),
                    size: 3,
                },
                OutputFile {
                    path: "img/a b.png".into(),
                    sha256: sha256_hex(b""),
                    size: 0,
                },
            ],
            meta: serde_json::json!({"line": "x", "reads": {"a.obj": "00"}}),
        };
        let bytes = proto::encode(&e);
        assert_eq!(proto::decode(&bytes), Ok(e.clone()));
        // SHA-256 of "abc", the FIPS 180-2 test vector.
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        // Every truncation is an error or a shorter entry, never a panic.
        for n in 0..bytes.len() {
            let _ = proto::decode(&bytes[..n]);
        }
        assert!(proto::decode(&[0x12, 0xff, 0xff, 0xff, 0xff, 0x0f]).is_err());
        assert!(Cache::new("https://cache.example", DEFAULT_TIMEOUT).is_err());
        assert!(Cache::new("http://127.0.0.1:9/prefix/", DEFAULT_TIMEOUT).is_ok());
    }
}
