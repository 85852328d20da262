//! One writer per output folder: `DIR/.gazeline.lock`, held with an OS advisory lock (`flock`)
//! for as long as a command writes there. The OS drops the lock when the process ends however it
//! ends (SIGKILL included), so a lock left by a killed run is never in the way: the next writer
//! takes it over, says so, and clears the killed run's temp files. A second writer while the
//! first is alive is refused with the first one's pid and command.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, IoContext, Result};

/// The lock file's name inside the output folder.
pub const LOCK_FILE: &str = ".gazeline.lock";

/// Held while alive; dropping it removes the lock file and releases the lock.
#[derive(Debug)]
pub struct OutputLock {
    path: PathBuf,
    file: Option<File>,
}

impl OutputLock {
    /// Take the lock of `dir` (created if needed) for `command` (`ingest`, `export`, ...).
    /// Temp files of a killed earlier writer are removed once the lock is held.
    pub fn acquire(dir: &Path, command: &str) -> Result<OutputLock> {
        std::fs::create_dir_all(dir).at(dir)?;
        let path = dir.join(LOCK_FILE);
        // A holder removes the file as it leaves; if it did so between our open and our lock,
        // we locked a file no one else can see, so open again.
        for _ in 0..8 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .at(&path)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => {
                    let mut holder = String::new();
                    let _ = file.read_to_string(&mut holder);
                    return Err(Error::invalid(
                        dir,
                        format!(
                            "another gazeline is writing to this folder ({}); wait for it to finish, or stop it, then run `{command}` again",
                            describe_holder(&holder)
                        ),
                    ));
                }
                Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
            }
            if !same_file(&file, &path) {
                continue;
            }
            let mut stale = String::new();
            let _ = file.read_to_string(&mut stale);
            if !stale.trim().is_empty() {
                tracing::warn!(
                    "{}: taking over the lock of a writer that ended without releasing it ({})",
                    dir.display(),
                    describe_holder(&stale)
                );
            }
            file.set_len(0).at(&path)?;
            file.seek(SeekFrom::Start(0)).at(&path)?;
            writeln!(file, "pid {}\ncommand {command}", std::process::id()).at(&path)?;
            file.sync_all().at(&path)?;
            let removed = remove_temp_files(dir)?;
            if removed > 0 {
                tracing::warn!(
                    "{}: removed {removed} temp file(s) of an interrupted earlier run",
                    dir.display()
                );
            }
            return Ok(OutputLock {
                path,
                file: Some(file),
            });
        }
        Err(Error::invalid(
            &path,
            "the lock file keeps being replaced by another writer; run the command again",
        ))
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        // Unlink while still holding the lock, so no one can lock the old file after us.
        let _ = std::fs::remove_file(&self.path);
        self.file.take();
    }
}

/// "pid 123, `ingest`" from the lock file's text.
fn describe_holder(text: &str) -> String {
    let field = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key).map(|v| v.trim().to_string()))
    };
    match (field("pid "), field("command ")) {
        (Some(pid), Some(cmd)) => format!("pid {pid}, `gazeline {cmd}`"),
        (Some(pid), None) => format!("pid {pid}"),
        _ => "holder unknown".to_string(),
    }
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.is_file()
}

/// Remove `write_atomic`'s temp files below `dir` (only safe while holding the lock: then no
/// writer is alive to own them). Returns how many were removed.
fn remove_temp_files(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for item in std::fs::read_dir(&d).at(&d)? {
            let item = item.at(&d)?;
            let kind = item.file_type().at(item.path())?;
            let name = item.file_name();
            if kind.is_dir() {
                stack.push(item.path());
            } else if kind.is_file()
                && name
                    .to_str()
                    .is_some_and(|n| n.starts_with(crate::fsutil::TEMP_PREFIX))
            {
                std::fs::remove_file(item.path()).at(item.path())?;
                removed += 1;
            }
        }
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_and_the_lock_file_goes_with_the_first() {
        let tmp = tempfile::tempdir().unwrap();
        let first = OutputLock::acquire(tmp.path(), "ingest").unwrap();
        let err = OutputLock::acquire(tmp.path(), "export")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("pid {}, `gazeline ingest`", std::process::id())),
            "{err}"
        );
        assert!(err.contains("run `export` again"), "{err}");
        drop(first);
        assert!(!tmp.path().join(LOCK_FILE).exists());
        let _again = OutputLock::acquire(tmp.path(), "export").unwrap();
    }

    #[test]
    fn a_stale_lock_file_is_taken_over_and_temp_files_cleared() {
        let tmp = tempfile::tempdir().unwrap();
        // What a killed writer leaves: the lock file (unlocked: the OS released it) and temps.
        std::fs::write(tmp.path().join(LOCK_FILE), "pid 999999\ncommand ingest\n").unwrap();
        std::fs::create_dir_all(tmp.path().join("episodes")).unwrap();
        let temp = tmp.path().join("episodes").join(".gazeline-tmp-abc");
        std::fs::write(&temp, b"half").unwrap();
        let keep = tmp.path().join("episodes").join("a.json");
        std::fs::write(&keep, b"{}").unwrap();
        let lock = OutputLock::acquire(tmp.path(), "ingest").unwrap();
        assert!(!temp.exists());
        assert!(keep.exists());
        let text = std::fs::read_to_string(tmp.path().join(LOCK_FILE)).unwrap();
        assert_eq!(
            text,
            format!("pid {}\ncommand ingest\n", std::process::id())
        );
        drop(lock);
    }
}
