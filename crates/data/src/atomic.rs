//! Write-then-rename output files: the one way every output of the engine is written.
//!
//! Data goes to a hidden temporary file `.<name>.tmp-<pid>-<n>` in the target's directory
//! (same filesystem, so the final `rename` is atomic; a unique name, so no file of the
//! user's is touched) and replaces the target only on `commit`, after an fsync of the file
//! and then of the directory. Dropping an uncommitted file deletes the temporary, so a
//! failed run (a full disk included) leaves no half-written file and never clobbers a good
//! one. A killed process cannot clean up: the next writer of the same target removes the
//! temporaries of processes that no longer run ([`sweep_stale`]).

use std::fs::{self, File};
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Distinguishes temporaries of several writers in one process (tests run in threads).
static NEXT_TEMP: AtomicU64 = AtomicU64::new(0);

/// A file being written under a temporary name; see the module docs.
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    temp: PathBuf,
    file: Option<BufWriter<File>>,
    /// Tracked here because `BufWriter`'s `stream_position` is a seek, which flushes.
    pos: u64,
}

impl AtomicFile {
    /// Creates `.<name>.tmp-<pid>-<n>` next to `target`, after removing the temporaries
    /// that killed writers of the same target left. Refuses a target that is a directory
    /// before anything is written, so a run learns of a bad `--out` before it starts.
    pub fn create(target: impl AsRef<Path>) -> Result<Self> {
        let target = target.as_ref().to_path_buf();
        check_target(&target)?;
        let name = target.file_name().expect("checked");
        let dir = parent_dir(&target);
        sweep_stale(&dir, |t| t == name);
        let n = NEXT_TEMP.fetch_add(1, Ordering::Relaxed);
        let mut temp_name = std::ffi::OsString::from(".");
        temp_name.push(name);
        temp_name.push(format!(".tmp-{}-{n}", std::process::id()));
        let temp = dir.join(temp_name);
        // create_new: never truncate someone else's temporary.
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| {
                Error::io(
                    &target,
                    format!("creating temporary file {}", temp.display()),
                    e,
                )
            })?;
        Ok(Self {
            target,
            temp,
            file: Some(BufWriter::with_capacity(1 << 20, file)),
            pos: 0,
        })
    }

    /// The path the file will have once committed.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Makes `commit` rename to `target` instead (same filesystem as the temporary, e.g.
    /// a sibling directory): for output whose final name depends on how it ended.
    pub fn retarget(&mut self, target: impl Into<PathBuf>) {
        self.target = target.into();
    }

    /// The temporary path being written.
    pub fn temp_path(&self) -> &Path {
        &self.temp
    }

    /// Flushes, syncs to disk and renames over the target. On error the temporary is
    /// removed (by `Drop`) and the target is untouched.
    pub fn commit(mut self) -> Result<()> {
        let file = self.file.take().expect("file present until commit or drop");
        let file = file
            .into_inner()
            .map_err(|e| Error::io(&self.target, "flushing the temporary file", e.into_error()))?;
        // Sync before rename so a crash cannot leave the new name on empty data.
        file.sync_all()
            .map_err(|e| Error::io(&self.target, "syncing the temporary file", e))?;
        drop(file);
        fs::rename(&self.temp, &self.target).map_err(|e| {
            Error::io(
                &self.target,
                format!("renaming {} over the target", self.temp.display()),
                e,
            )
        })?;
        // Committed: nothing left for Drop to clean up.
        self.temp = PathBuf::new();
        if let Some(dir) = self.target.parent().filter(|d| !d.as_os_str().is_empty()) {
            // Best effort: persist the rename itself. Not every filesystem allows it.
            let _ = File::open(dir).and_then(|d| d.sync_all());
        }
        Ok(())
    }

    fn file(&mut self) -> &mut BufWriter<File> {
        self.file
            .as_mut()
            .expect("file present until commit or drop")
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.temp.as_os_str().is_empty() {
            drop(self.file.take());
            let _ = fs::remove_file(&self.temp);
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file().write(buf)?;
        self.pos += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file().flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.pos = self.file().seek(pos)?;
        Ok(self.pos)
    }

    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.pos)
    }
}

/// Checks that `target` can become a file: it has a file name and is not a directory.
/// Commands call this for every output path before their first step.
pub fn check_target(target: &Path) -> Result<()> {
    if target.file_name().is_none() {
        return Err(Error::invalid_input(
            target,
            "the output path has no file name",
        ));
    }
    if target.is_dir() {
        return Err(Error::invalid_input(
            target,
            "is a directory; expected the path of a file to write",
        ));
    }
    Ok(())
}

/// Writes `bytes` to `target` atomically (see the module docs).
pub fn write(target: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(target)?;
    f.write_all(bytes)
        .map_err(|e| Error::io(&f.target, "writing the temporary file", e))?;
    f.commit()
}

fn parent_dir(target: &Path) -> PathBuf {
    match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Removes the temporaries `.<target>.tmp-<pid>-<n>` in `dir` whose `target` name passes
/// `ours` and whose process no longer runs: what killed writers leave. Live processes'
/// temporaries (a concurrent writer's) are kept. Process liveness is read from `/proc`;
/// where there is none, nothing is removed.
pub fn sweep_stale(dir: &Path, ours: impl Fn(&std::ffi::OsStr) -> bool) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some((target, tail)) = name
            .to_str()
            .and_then(|n| n.strip_prefix('.'))
            .and_then(|rest| rest.rsplit_once(".tmp-"))
        else {
            continue;
        };
        let Some((pid, n)) = tail.split_once('-') else {
            continue;
        };
        let (Ok(pid), true) = (pid.parse::<u32>(), n.parse::<u64>().is_ok()) else {
            continue;
        };
        let alive = pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists();
        if !alive && ours(std::ffi::OsStr::new(target)) {
            let _ = fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("lf-data-atomic-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn commit_replaces_target() {
        let dir = scratch_dir("commit");
        let target = dir.join("out.bin");
        fs::write(&target, b"old").unwrap();
        let mut f = AtomicFile::create(&target).unwrap();
        assert!(
            f.temp_path()
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with(".out.bin.tmp-")
        );
        f.write_all(b"new contents").unwrap();
        assert_eq!(
            fs::read(&target).unwrap(),
            b"old",
            "target untouched before commit"
        );
        f.commit().unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"new contents");
        assert_eq!(entries(&dir), ["out.bin"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn drop_without_commit_removes_temporary() {
        let dir = scratch_dir("drop");
        let target = dir.join("out.bin");
        fs::write(&target, b"old").unwrap();
        {
            let mut f = AtomicFile::create(&target).unwrap();
            f.write_all(b"half").unwrap();
            assert!(f.temp_path().exists());
        }
        assert_eq!(fs::read(&target).unwrap(), b"old");
        assert_eq!(entries(&dir), ["out.bin"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_swept() {
        let dir = scratch_dir("sweep");
        let target = dir.join("out.bin");
        // No process has a PID above Linux's pid_max (2^22).
        let dead = dir.join(".out.bin.tmp-4000000000-0");
        let live = dir.join(format!(".out.bin.tmp-{}-999", std::process::id()));
        let other = dir.join(".other.bin.tmp-4000000000-0");
        let users = dir.join("out.tmp");
        for p in [&dead, &live, &other, &users] {
            fs::write(p, b"x").unwrap();
        }
        write(&target, b"new").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"new");
        // Only the dead writer's temporary of this target goes; a user's `out.tmp` stays.
        assert_eq!(
            entries(&dir),
            [
                ".other.bin.tmp-4000000000-0".to_string(),
                format!(".out.bin.tmp-{}-999", std::process::id()),
                "out.bin".into(),
                "out.tmp".into()
            ]
        );
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_directory_target_is_refused_before_writing() {
        let dir = scratch_dir("dir-target");
        let err = AtomicFile::create(&dir).unwrap_err();
        assert!(err.to_string().contains("is a directory"), "{err}");
        assert!(entries(&dir).is_empty());
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn missing_directory_error_names_target() {
        let target = std::env::temp_dir().join("lf-data-no-such-dir/x/out.mcap");
        let err = AtomicFile::create(&target).unwrap_err();
        assert_eq!(err.path(), target);
        assert!(err.to_string().contains("creating temporary file"), "{err}");
    }
}
