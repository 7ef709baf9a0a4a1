//! The memory this process may use, for the default tile bound: the host's physical memory
//! (`MemTotal` of `/proc/meminfo`), or the cgroup's limit where it is lower (`memory.max` of
//! cgroup v2, `memory.limit_in_bytes` of v1), as a container's limit is what the kernel
//! enforces. `None` off Linux or where neither can be read.

use std::path::Path;

/// Fraction of the memory the default `--tile-memory-mb` takes (the process's RSS stays
/// within 1.5x of the bound, so about 3/8 of the memory in all).
pub const DEFAULT_FRACTION: u64 = 4;

/// The smallest default bound, MiB (a host reporting less still gets this).
pub const DEFAULT_MIN_MB: u64 = 64;

/// Bytes of memory this process may use, if known.
pub fn limit_bytes() -> Option<u64> {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| mem_total(&s));
    let cgroup = cgroup_limit(Path::new("/sys/fs/cgroup"));
    match (total, cgroup) {
        (Some(t), Some(c)) => Some(t.min(c)),
        (t, c) => t.or(c),
    }
}

/// The default tile bound, MiB: a quarter of [`limit_bytes`], at least [`DEFAULT_MIN_MB`]
/// (that, where the memory is unknown).
pub fn default_tile_memory_mb() -> u64 {
    default_for(limit_bytes())
}

fn default_for(limit: Option<u64>) -> u64 {
    limit.map_or(DEFAULT_MIN_MB, |b| {
        ((b / DEFAULT_FRACTION) >> 20).max(DEFAULT_MIN_MB)
    })
}

/// `MemTotal` of a `/proc/meminfo` text, bytes.
fn mem_total(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemTotal:"))?;
    let mut words = line["MemTotal:".len()..].split_whitespace();
    let value: u64 = words.next()?.parse().ok()?;
    match words.next() {
        Some("kB") => value.checked_mul(1024),
        None => Some(value),
        Some(_) => None,
    }
}

/// The cgroup limit under `root`, bytes (v2's `memory.max`, else v1's
/// `memory/memory.limit_in_bytes`); `None` where unlimited or unreadable.
fn cgroup_limit(root: &Path) -> Option<u64> {
    let read = |p: &str| std::fs::read_to_string(root.join(p)).ok();
    let v2 = read("memory.max").and_then(|s| parse_limit(&s));
    v2.or_else(|| read("memory/memory.limit_in_bytes").and_then(|s| parse_limit(&s)))
}

/// A cgroup limit file's value: `max` (v2) or a v1 value near `i64::MAX` means no limit.
fn parse_limit(text: &str) -> Option<u64> {
    let v: u64 = text.trim().parse().ok()?;
    (v < 1 << 60).then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_mem_total() {
        let meminfo = "MemTotal:       24576000 kB\nMemFree:        1000 kB\n";
        assert_eq!(mem_total(meminfo), Some(24_576_000 * 1024));
        assert_eq!(mem_total("MemFree: 1 kB\n"), None);
        assert_eq!(mem_total("MemTotal: x kB\n"), None);
        assert_eq!(mem_total("MemTotal: 5 MB\n"), None);
    }

    #[test]
    fn cgroup_values() {
        assert_eq!(parse_limit("max\n"), None);
        assert_eq!(parse_limit("9223372036854771712\n"), None);
        assert_eq!(parse_limit("2147483648\n"), Some(2 << 30));
        let dir = std::env::temp_dir().join(format!("hrmap-cgroup-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("memory")).unwrap();
        assert_eq!(cgroup_limit(&dir), None);
        std::fs::write(dir.join("memory/memory.limit_in_bytes"), "1073741824\n").unwrap();
        assert_eq!(cgroup_limit(&dir), Some(1 << 30));
        std::fs::write(dir.join("memory.max"), "536870912\n").unwrap();
        assert_eq!(cgroup_limit(&dir), Some(512 << 20));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn default_is_a_quarter_with_a_floor() {
        assert_eq!(default_for(Some(24 << 30)), 6 << 10);
        assert_eq!(default_for(Some(1 << 30)), 256);
        assert_eq!(default_for(Some(100 << 20)), DEFAULT_MIN_MB);
        assert_eq!(default_for(None), DEFAULT_MIN_MB);
        assert!(default_tile_memory_mb() >= DEFAULT_MIN_MB);
    }
}
