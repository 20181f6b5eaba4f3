//! Files that are whole or not there: written to a temporary name beside
//! them, flushed to the disk, renamed into place, and the directory flushed
//! so that the rename itself survives a power loss. A crash at any moment
//! leaves the old file (or none) and, at worst, a stale temporary one,
//! never half a file under the real name.

use std::io::Write as _;
use std::path::{Path, PathBuf};

/// The temporary name of `path` while this process writes it:
/// `.NAME.PID.tmp` in the same directory (a rename across file systems
/// would be a copy). The pid keeps two processes writing the same file
/// (two runs into one `--out`) from renaming each other's half-written one.
pub fn temp_path_of(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

/// Writes `bytes` to `path` atomically: temporary file, `fsync`, rename,
/// `fsync` of the directory. On error the temporary file is removed and
/// `path` is as it was. The error is the I/O error alone: the caller names
/// the file.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temp_path_of(path);
    let written = (|| {
        // `create` truncates a temporary file a crash left behind.
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    sync_dir_of(path)
}

/// `fsync` of the directory that holds `path`: what makes a rename or a
/// new name in it durable.
pub fn sync_dir_of(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    };
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_replaces_the_file_whole_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("summary.json");
        std::fs::write(&path, "old").expect("old");
        write_atomically(&path, b"new").expect("write");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), "new");
        assert!(!temp_path_of(&path).exists(), "the temporary file is gone");
    }

    #[test]
    fn a_crash_between_write_and_rename_leaves_the_old_file_intact_and_the_next_write_wins() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("summary.json");
        std::fs::write(&path, "{\"old\": true}").expect("old");
        // What a writer killed before its rename leaves: half a new file
        // under the temporary name.
        std::fs::write(temp_path_of(&path), "{\"new\": tr").expect("torn");
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            "{\"old\": true}",
            "readers see the old file whole"
        );
        write_atomically(&path, b"{\"new\": true}").expect("write");
        assert_eq!(
            std::fs::read_to_string(&path).expect("read"),
            "{\"new\": true}"
        );
        assert!(!temp_path_of(&path).exists());
    }

    #[test]
    fn a_failed_atomic_write_leaves_what_was_there_and_no_temporary_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        // The rename cannot replace a directory that holds a file.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir(&blocked).expect("dir");
        std::fs::write(blocked.join("x"), "x").expect("fill");
        assert!(write_atomically(&blocked, b"new").is_err());
        assert!(
            !temp_path_of(&blocked).exists(),
            "the temporary file is removed"
        );
        assert_eq!(
            std::fs::read_to_string(blocked.join("x")).expect("read"),
            "x"
        );
    }
}
