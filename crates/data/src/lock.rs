//! One run per directory: an exclusive lock on a run or dataset directory.
//!
//! Two `lf train` (or two `lf generate`) into one directory would interleave their logs
//! and redo each other's work. The first takes an advisory lock on `DIR/.lf.lock` (the
//! operating system's file lock, released when the process ends however it ends) and
//! writes its PID there; a second is refused with a message naming that PID.

use std::fs::{File, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The lock file's name inside a locked directory.
pub const LOCK_FILE: &str = ".lf.lock";

/// An exclusive lock on a directory, held until dropped (or the process ends).
#[derive(Debug)]
pub struct DirLock {
    _file: File,
    path: PathBuf,
}

impl DirLock {
    /// Locks `dir` (which must exist) for `what` (e.g. "lf train"), or refuses because
    /// another process holds it.
    pub fn acquire(dir: &Path, what: &str) -> Result<Self> {
        let path = dir.join(LOCK_FILE);
        let mut file = File::options()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, "opening the directory's lock file", e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.lines().next().unwrap_or("").trim();
                let who = if holder.is_empty() {
                    "another process".to_string()
                } else {
                    format!("another process (PID {holder})")
                };
                return Err(Error::busy(
                    dir,
                    format!(
                        "{who} is already running in this directory ({} is locked); \
                         wait for it to end or give {what} another directory",
                        path.display()
                    ),
                ));
            }
            Err(TryLockError::Error(e)) => {
                return Err(Error::io(&path, "locking the directory", e));
            }
        }
        // Ours now: record who holds it, for the message a second run gets.
        let pid = format!("{}\n{what}\n", std::process::id());
        file.set_len(0)
            .and_then(|_| file.rewind())
            .and_then(|_| file.write_all(pid.as_bytes()))
            .and_then(|_| file.flush())
            .map_err(|e| Error::io(&path, "writing the lock file", e))?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_with_the_holders_pid_and_released_on_drop() {
        let dir = std::env::temp_dir().join(format!("lf-data-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let first = DirLock::acquire(&dir, "lf train").unwrap();
        let err = DirLock::acquire(&dir, "lf train").unwrap_err().to_string();
        assert!(
            err.contains(&format!("PID {}", std::process::id())),
            "{err}"
        );
        assert!(err.contains("already running"), "{err}");
        drop(first);
        DirLock::acquire(&dir, "lf train").expect("free again once the holder is gone");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
