//! File safety shared by every dualpose crate that writes or verifies files:
//!
//! - [`write_atomically`] (and [`temporary_file_in`] for other writers): a file appears whole or not at all (a temporary file in the same
//!   folder, persisted by rename), so an interrupted write never leaves a half-written
//!   checkpoint, cache manifest, report or plot, and the old file survives a failed write;
//! - [`checksum`] / [`file_checksum`]: the 64-bit XXH3 hash of a byte string or file, as 16 hex
//!   digits, for detecting corrupted checkpoints and cache shards;
//! - [`FolderLock`]: an advisory lock on a folder (a `.lock` file), so two processes never
//!   write the same run.
//!
//! ```
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("state.json");
//! dualpose_io::write_atomically(&path, b"{}").unwrap();
//! assert_eq!(dualpose_io::file_checksum(&path).unwrap(), dualpose_io::checksum(b"{}"));
//! ```

#![warn(missing_docs)]

use std::fs::File;
use std::hash::Hasher;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` through a temporary file in the same folder that is then renamed
/// over `path`. On Unix the file is `rw-r--r--`, as a plain `std::fs::write` usually gives.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut file = temporary_file_in(folder)?;
    file.write_all(bytes)?;
    file.as_file().sync_data()?;
    file.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// A temporary file in `folder` (removed when dropped unless persisted) for a caller that writes
/// through its own writer before renaming it into place with `persist`. On Unix it is
/// `rw-r--r--`, as a plain `std::fs::write` usually gives (tempfile's own default is 0o600).
pub fn temporary_file_in(folder: &Path) -> std::io::Result<tempfile::NamedTempFile> {
    let mut builder = tempfile::Builder::new();
    builder.prefix(".tmp-");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o644));
    }
    builder.tempfile_in(folder)
}

/// The XXH3-64 hash of `bytes` as 16 lowercase hex digits.
pub fn checksum(bytes: &[u8]) -> String {
    format!("{:016x}", twox_hash::XxHash3_64::oneshot(bytes))
}

/// The XXH3-64 hash of a file's content, read in 1 MiB blocks.
pub fn file_checksum(path: &Path) -> std::io::Result<String> {
    reader_checksum(File::open(path)?)
}

/// The XXH3-64 hash of everything `reader` yields, read in 1 MiB blocks (an open file: the
/// bytes of that very file, even if its path now names another).
pub fn reader_checksum(mut reader: impl Read) -> std::io::Result<String> {
    let mut hasher = twox_hash::XxHash3_64::new();
    let mut block = vec![0u8; 1 << 20];
    loop {
        let n = reader.read(&mut block)?;
        if n == 0 {
            break;
        }
        hasher.write(&block[..n]);
    }
    Ok(format!("{:016x}", hasher.finish()))
}

/// An advisory, exclusive lock on a folder, held until dropped: the file `<folder>/.lock`,
/// locked with the operating system's file lock (released by the OS when the process dies) and
/// holding the owner's process id for messages.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    path: PathBuf,
}

/// Why a [`FolderLock`] could not be taken.
#[derive(Debug)]
pub enum LockError {
    /// Another process holds the lock; its process id when it wrote one.
    Held {
        /// The lock file.
        path: PathBuf,
        /// The owner's process id.
        pid: Option<u32>,
    },
    /// The lock file could not be created or locked.
    Io {
        /// The lock file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

impl std::fmt::Display for LockError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Held { path, pid } => {
                let folder = path.parent().unwrap_or(path);
                match pid {
                    Some(pid) => write!(f, "{} is in use by process {pid}", folder.display()),
                    None => write!(f, "{} is in use by another process", folder.display()),
                }
            }
            Self::Io { path, source } => write!(f, "locking {}: {source}", path.display()),
        }
    }
}

impl std::error::Error for LockError {}

impl FolderLock {
    /// Takes the lock of `folder` (created if missing) without waiting.
    pub fn acquire(folder: &Path) -> Result<Self, LockError> {
        let path = folder.join(".lock");
        let io = |source| LockError::Io {
            path: path.clone(),
            source,
        };
        std::fs::create_dir_all(folder).map_err(io)?;
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                return Err(LockError::Held {
                    pid: text.trim().parse().ok(),
                    path,
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(e)),
        }
        file.set_len(0)
            .and_then(|()| file.write_all(std::process::id().to_string().as_bytes()))
            .and_then(|()| file.flush())
            .map_err(io)?;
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
    fn atomic_writes_replace_whole_files_with_readable_permissions() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.txt");
        write_atomically(&path, b"first").unwrap();
        write_atomically(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left behind");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(
                mode & 0o044,
                0o044,
                "readable by group and others: {mode:o}"
            );
        }
        // A folder that does not exist is an error and writes nothing.
        assert!(write_atomically(&dir.path().join("missing/b.txt"), b"x").is_err());
    }

    #[test]
    fn checksums_change_with_one_flipped_bit() {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = vec![7u8; 3 << 20];
        let path = dir.path().join("blob");
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(file_checksum(&path).unwrap(), checksum(&bytes));
        bytes[2 << 20] ^= 1;
        assert_ne!(checksum(&bytes), file_checksum(&path).unwrap());
        assert_eq!(checksum(b"").len(), 16);
    }

    #[test]
    fn a_locked_folder_is_refused_until_released() {
        let dir = tempfile::tempdir().unwrap();
        let first = FolderLock::acquire(dir.path()).unwrap();
        let second = FolderLock::acquire(dir.path()).unwrap_err();
        let message = second.to_string();
        assert!(
            message.contains(&dir.path().display().to_string())
                && message.contains(&std::process::id().to_string()),
            "{message}"
        );
        drop(first);
        FolderLock::acquire(dir.path()).unwrap();
    }
}
