//! Atomic writes: every output goes to a temp file in the same folder and is renamed into place,
//! so a crash never leaves a file under its final name that looks complete and is not.

use std::io::{BufWriter, Read, Write};
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::{Error, IoContext, Result};

/// Name prefix of the temp files; anything starting with it is never a finished output.
pub const TEMP_PREFIX: &str = ".gazeline-tmp-";

/// Write `path` atomically with `fill`, which gets a buffered writer over a temp file.
pub fn write_atomic<F>(path: &Path, fill: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<&mut std::fs::File>) -> Result<()>,
{
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).at(dir)?;
    let mut tmp = tempfile::Builder::new()
        .prefix(TEMP_PREFIX)
        .tempfile_in(dir)
        .at(dir)?;
    {
        let mut w = BufWriter::new(tmp.as_file_mut());
        fill(&mut w)?;
        // The temp file holds what the buffer passed on so far: a write cut in the middle.
        test_pause::point("mid-write", path);
        w.flush().at(path)?;
    }
    // tempfile creates 0600; outputs are ordinary files that others on the machine may read.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .at(path)?;
    }
    tmp.as_file().sync_all().at(path)?;
    test_pause::point("before-rename", path);
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    test_pause::point("after-rename", path);
    Ok(())
}

/// Write `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes).at(path))
}

/// The crash-safety test's hook (`tests/crash_safety.rs`): with `GAZELINE_TEST_PAUSE_AT=N`, the
/// thread that reaches the N-th write point (1-based, counted over the process) says so on
/// stderr and stops there for good, so the test can SIGKILL the process at a known point in
/// its writing. Without the variable a point costs one relaxed atomic load.
mod test_pause {
    use std::path::Path;
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::OnceLock;

    /// The marker line's prefix, read by the test.
    pub const MARKER: &str = "gazeline-test-paused";

    static PAUSE_AT: OnceLock<Option<u64>> = OnceLock::new();
    static POINTS: AtomicU64 = AtomicU64::new(0);

    pub fn point(phase: &str, path: &Path) {
        let Some(at) = *PAUSE_AT.get_or_init(|| {
            std::env::var("GAZELINE_TEST_PAUSE_AT")
                .ok()
                .and_then(|v| v.parse().ok())
        }) else {
            return;
        };
        let n = POINTS.fetch_add(1, Ordering::SeqCst) + 1;
        if n == at {
            eprintln!("{MARKER} {n} {phase} {}", path.display());
            loop {
                std::thread::park();
            }
        }
    }
}

/// Streaming SHA-256 of a file: (lowercase hex, size in bytes).
pub fn sha256_file(path: &Path) -> Result<(String, u64)> {
    let mut file = std::fs::File::open(path).at(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut bytes = 0u64;
    loop {
        let n = file.read(&mut buf).at(path)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        bytes += n as u64;
    }
    let hex = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<String>();
    Ok((hex, bytes))
}
