//! Limits that protect the machine, each checked before the work or the allocation it guards,
//! each refused with a message naming the limit and the flag that raises it. The command line
//! sets them once at start (`--max-memory`, `--max-samples`, `--max-core-seconds`); the library
//! reads them here.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// Default memory budget for what one file may make vtex allocate when it is decoded (8 GiB:
/// two jobs fit in this project's 24 GiB machines with room to spare).
pub const DEFAULT_MAX_MEMORY: u64 = 8 << 30;
/// Default bound on a render's total samples, width x height x spp (2^31: 4096 x 4096 at 128
/// spp).
pub const DEFAULT_MAX_SAMPLES: u64 = 1 << 31;
/// Default bound on a render's estimated cost in core-seconds (`render::cost`): one core-hour,
/// half an hour of this project's 2-core machines.
pub const DEFAULT_MAX_CORE_SECONDS: f64 = 3600.0;

static MAX_MEMORY: AtomicU64 = AtomicU64::new(DEFAULT_MAX_MEMORY);
static MAX_SAMPLES: AtomicU64 = AtomicU64::new(DEFAULT_MAX_SAMPLES);
/// The bits of an `f64`.
static MAX_CORE_SECONDS: AtomicU64 = AtomicU64::new(DEFAULT_MAX_CORE_SECONDS.to_bits());

static ALLOW_OUTSIDE: AtomicBool = AtomicBool::new(false);

/// Whether files an asset names (material libraries, textures, buffers, images) may lie outside
/// the asset's folder (`--allow-outside`: for a user's own tree, never for assets from elsewhere).
pub fn allow_outside() -> bool {
    ALLOW_OUTSIDE.load(Ordering::Relaxed)
}

pub fn set_allow_outside(allow: bool) {
    ALLOW_OUTSIDE.store(allow, Ordering::Relaxed);
}

pub fn max_memory() -> u64 {
    MAX_MEMORY.load(Ordering::Relaxed)
}

pub fn set_max_memory(bytes: u64) {
    MAX_MEMORY.store(bytes, Ordering::Relaxed);
}

pub fn max_samples() -> u64 {
    MAX_SAMPLES.load(Ordering::Relaxed)
}

pub fn set_max_samples(n: u64) {
    MAX_SAMPLES.store(n, Ordering::Relaxed);
}

pub fn max_core_seconds() -> f64 {
    f64::from_bits(MAX_CORE_SECONDS.load(Ordering::Relaxed))
}

pub fn set_max_core_seconds(seconds: f64) {
    MAX_CORE_SECONDS.store(seconds.to_bits(), Ordering::Relaxed);
}

/// `Some(message)` when decoding `count` records of about `bytes_each` bytes would pass the
/// memory budget.
pub fn memory_exceeded(what: &str, count: u64, bytes_each: u64) -> Option<String> {
    let need = count.saturating_mul(bytes_each);
    (need > max_memory()).then(|| {
        format!(
            "{count} {what} need about {} MiB to decode, more than the limit of {} MiB (raise it with --max-memory MIB)",
            need >> 20,
            max_memory() >> 20
        )
    })
}

/// Peak resident memory of this process so far (Linux `VmHWM`), or 0 where unknown.
pub fn peak_rss_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|k| k.parse::<u64>().ok())
            })
        })
        .map_or(0, |kb| kb * 1024)
}

/// Processor time of this process so far, every thread's user and system time together
/// (Linux `/proc/self/stat`, in the kernel's fixed 100 Hz user ticks), in seconds; 0 where
/// unknown.
pub fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            // Fields after the command name, which is in parentheses and may hold spaces:
            // utime and stime are the 14th and 15th fields of the line, 12th and 13th after it.
            let rest = &s[s.rfind(')')? + 1..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
            Some(ticks as f64 / 100.0)
        })
        .unwrap_or(0.0)
}
