//! Writing output files so that nobody ever sees half of one.
//!
//! Every file conegrid writes (maps, truth maps, simulated logs) is staged in a temporary
//! file next to its final name, flushed and synced, and only then renamed over that name.
//! A rename within one directory is atomic, so a reader (map_server, a viewer, a resumed
//! run) sees the old file or the new one, never a mixture, and an error (full disk, bad
//! input found late) leaves the old file as it was. Files that belong together are all
//! staged before the first is renamed, so an error while writing one of them
//! changes none.
//!
//! Outputs are made the way `File::create` makes them (mode 0666 less the umask), not
//! owner-only as temporary files are: maps are meant to be shared, and map_server often
//! runs as another user.

use crate::error::{Error, Result};
use std::ffi::OsString;
use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use tempfile::NamedTempFile;

/// `prefix` with `suffix` appended to its whole file name, never replacing an
/// extension: `out/intel.5cm` and `.pgm` give `out/intel.5cm.pgm`, because map names
/// often carry dots (resolutions, dates).
pub(crate) fn with_suffix(prefix: &Path, suffix: &str) -> PathBuf {
    let mut s = OsString::from(prefix.as_os_str());
    s.push(suffix);
    PathBuf::from(s)
}

/// The directory a file goes to (`.` for a bare file name).
pub(crate) fn directory_of(file: &Path) -> PathBuf {
    match file.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Rejects prefixes that name a directory rather than a file, such as `maps/`, which
/// would silently produce hidden files `maps/.pgm` and so on.
pub(crate) fn check_prefix(prefix: &Path) -> Result<()> {
    let s = prefix.as_os_str().as_encoded_bytes();
    let ends_in_separator = s
        .last()
        .is_some_and(|&c| c == b'/' || (cfg!(windows) && c == b'\\'));
    if s.is_empty() || ends_in_separator || prefix.file_name().is_none() {
        return Err(Error::Config(format!(
            "map prefix {:?} must end in a file name, e.g. out/map",
            prefix.display().to_string()
        )));
    }
    Ok(())
}

/// Checks that each target's directory exists and that no target is a directory, before
/// anything is staged: a directory in the way would make its rename fail after others
/// had been done. The directory is not created (a typo in an output path should not
/// scatter files).
pub(crate) fn check_targets(targets: &[&Path]) -> Result<()> {
    for target in targets {
        let dir = directory_of(target);
        match fs::metadata(&dir) {
            Ok(m) if m.is_dir() => {}
            Ok(_) => return Err(Error::io(dir, io::ErrorKind::NotADirectory.into())),
            Err(e) => return Err(Error::io(dir, e)),
        }
        if fs::symlink_metadata(target).is_ok_and(|m| m.is_dir()) {
            return Err(Error::io(target, io::ErrorKind::IsADirectory.into()));
        }
    }
    Ok(())
}

/// A complete, synced temporary file waiting to be renamed over its target. Dropping it
/// deletes the temporary.
#[derive(Debug)]
pub(crate) struct Staged {
    tmp: NamedTempFile,
    target: PathBuf,
}

impl Staged {
    /// The temporary file's path (`.NAME.XXXXXX.tmp` next to the target).
    #[cfg(test)]
    pub(crate) fn temporary(&self) -> &Path {
        self.tmp.path()
    }
}

/// Writes one file's content to a fresh temporary file next to `target`, flushed and
/// synced. Errors name `target` (or its directory, when no temporary can be made there).
///
/// The temporary is named after its target (`.NAME.XXXXXX.tmp`) so that one left behind by
/// a crash says what it was; it is created in the target's directory because a rename is
/// only atomic within one file system.
pub(crate) fn stage(
    target: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<Staged> {
    let dir = directory_of(target);
    let mut name = OsString::from(".");
    name.push(target.file_name().unwrap_or_default());
    name.push(".");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&name).suffix(".tmp");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(&dir).map_err(|e| Error::io(&dir, e))?;
    {
        let mut out = BufWriter::new(tmp.as_file_mut());
        write(&mut out)
            .and_then(|()| out.flush())
            .map_err(|e| Error::io(target, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| Error::io(target, e))?;
    Ok(Staged {
        tmp,
        target: target.to_path_buf(),
    })
}

/// Renames staged files over their targets, in the order given, and makes the renames
/// durable. Renames within one directory only fail if the directory itself changed
/// (permissions, removal); then the files renamed so far are already the new ones.
pub(crate) fn commit(staged: impl IntoIterator<Item = Staged>) -> Result<()> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    for Staged { tmp, target } in staged {
        tmp.persist(&target)
            .map_err(|e| Error::io(&target, e.error))?;
        let dir = directory_of(&target);
        if !dirs.contains(&dir) {
            dirs.push(dir);
        }
    }
    for dir in &dirs {
        sync_directory(dir);
    }
    Ok(())
}

/// Writes the file `target` atomically: staged by `write`, then renamed into place.
/// Errors are [`Error::Io`] naming the file or its directory; on error `target` is
/// unchanged and no temporary is left behind.
pub fn write_file(
    target: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    check_targets(&[target])?;
    commit([stage(target, write)?])
}

/// Makes renames durable. Best effort: not every platform or file system can sync a
/// directory, and the files themselves are already complete.
fn sync_directory(dir: &Path) {
    #[cfg(unix)]
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    #[cfg(not(unix))]
    let _ = dir;
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The names in `dir`, sorted: what a test sees left behind.
    pub(crate) fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn suffixes_append_to_the_whole_name() {
        assert_eq!(
            with_suffix(Path::new("out/intel.5cm"), ".pgm"),
            PathBuf::from("out/intel.5cm.pgm")
        );
        assert_eq!(directory_of(Path::new("m.pgm")), PathBuf::from("."));
        assert_eq!(directory_of(Path::new("a/m.pgm")), PathBuf::from("a"));
    }

    #[test]
    fn a_failing_stage_removes_the_temporaries() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("m.png");
        let err = stage(&target, |w| {
            w.write_all(b"half")?;
            Err(io::Error::other("disk full"))
        })
        .unwrap_err();
        assert!(
            matches!(&err, Error::Io { path, .. } if path == &target),
            "{err:?}"
        );
        let ok = stage(&target, |w| w.write_all(b"x")).unwrap();
        let name = ok
            .temporary()
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        assert!(
            name.starts_with(".m.png.") && name.ends_with(".tmp"),
            "{name}"
        );
        drop(ok);
        assert!(entries(dir.path()).is_empty());
    }

    #[test]
    fn write_file_replaces_by_rename_and_is_readable_by_others() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sim.log");
        write_file(&target, |w| w.write_all(b"old")).unwrap();
        let held = fs::File::open(&target).unwrap();
        write_file(&target, |w| w.write_all(b"new")).unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"new");
        let mut still = Vec::new();
        io::Read::read_to_end(&mut &held, &mut still).unwrap();
        assert_eq!(still, b"old", "the old inode is untouched");
        assert_eq!(entries(dir.path()), ["sim.log"]);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = fs::metadata(&target).unwrap().permissions().mode();
            assert_ne!(mode & 0o044, 0, "readable beyond the owner (mode {mode:o})");
        }
        let err = write_file(&dir.path().join("no/such/dir/x"), |w| w.write_all(b"x"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("no/such/dir"), "{err}");
    }
}
