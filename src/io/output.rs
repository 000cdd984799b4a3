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
//! **Sets of files** (`commit_set`): renames of several files cannot be one atomic
//! step, so a process killed between them (SIGKILL, power loss) would leave a torn set: a
//! new `.pgm` beside an old `.yaml`. Before the first rename, a journal
//! (`.NAME.commit` beside the first target, itself written by rename) lists every
//! staged temporary and its target; it is removed after the last rename. A set on disk
//! therefore is, at every moment, either complete (the old files or the new ones, no
//! journal) or described by its journal, whose temporaries are complete files: the
//! next writer or reader of that set (`finish_interrupted`) does the remaining renames
//! first, so no conegrid command ever reads or builds on a torn set. Temporaries a kill
//! left before the journal was written are removed by the next writer of their target.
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

/// The journal's `format` value.
const JOURNAL_FORMAT: &str = "conegrid-commit";

/// What a journal holds: each temporary and the target it is renamed over, in order.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Journal {
    format: String,
    renames: Vec<(PathBuf, PathBuf)>,
}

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
    let mut tmp = temporary_for(target)?;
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

/// A file written over a whole run (a recording): its temporary is made when the run
/// starts and renamed over `target` only when the run ends well ([`Streaming::commit`]),
/// so a run that fails or is killed leaves the old file, or none, and never a truncated
/// one.
#[cfg(feature = "foxglove")]
#[derive(Debug)]
pub(crate) struct Streaming {
    tmp: NamedTempFile,
    target: PathBuf,
}

#[cfg(feature = "foxglove")]
impl Streaming {
    /// The temporary for `target`, empty; errors as [`stage`]'s.
    pub(crate) fn create(target: &Path) -> Result<Streaming> {
        check_targets(&[target])?;
        Ok(Streaming {
            tmp: temporary_for(target)?,
            target: target.to_path_buf(),
        })
    }

    /// The file the temporary becomes.
    pub(crate) fn target(&self) -> &Path {
        &self.target
    }

    /// Another handle on the temporary, to write the content through.
    pub(crate) fn file(&self) -> Result<fs::File> {
        self.tmp
            .as_file()
            .try_clone()
            .map_err(|e| Error::io(&self.target, e))
    }

    /// Syncs the temporary (the caller has flushed what it wrote) and renames it over the
    /// target.
    pub(crate) fn commit(self) -> Result<()> {
        self.tmp
            .as_file()
            .sync_all()
            .map_err(|e| Error::io(&self.target, e))?;
        commit([Staged {
            tmp: self.tmp,
            target: self.target,
        }])
    }
}

/// A fresh temporary file next to `target`, named after it.
fn temporary_for(target: &Path) -> Result<NamedTempFile> {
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
    builder
        .tempfile_in(&dir)
        .map_err(|e| Error::io(&dir, without_temporary_name(e)))
}

/// Renames staged files over their targets, in the order given, and makes the renames
/// durable. Renames within one directory only fail if the directory itself changed
/// (permissions, removal); then the files renamed so far are already the new ones.
pub(crate) fn commit(staged: impl IntoIterator<Item = Staged>) -> Result<()> {
    let mut dirs: Vec<PathBuf> = Vec::new();
    for Staged { tmp, target } in staged {
        tmp.persist(&target)
            .map_err(|e| Error::io(&target, without_temporary_name(e.error)))?;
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

/// The operating system's error without the temporary file's name that tempfile adds
/// to it (`... at path "/dir/.m.pgm.a1B2c3.tmp"`): our errors name the target, and a
/// hidden name the user never gave only confuses.
fn without_temporary_name(e: io::Error) -> io::Error {
    if e.raw_os_error().is_some() {
        return e;
    }
    // tempfile's wrapper prints `{error} at path {path:?}` and hides the source.
    let text = e.to_string();
    match text.find(" at path ") {
        Some(at) => io::Error::new(e.kind(), text[..at].to_string()),
        None => e,
    }
}

/// The journal of the file set whose first file is `first_target`: `.NAME.commit`
/// beside it.
pub(crate) fn journal_for(first_target: &Path) -> PathBuf {
    let mut name = OsString::from(".");
    name.push(first_target.file_name().unwrap_or_default());
    name.push(".commit");
    directory_of(first_target).join(name)
}

/// Renames staged files over their targets as one set (see the module docs): a journal
/// first, then the renames in order, then the journal is removed. One file needs no
/// journal.
pub(crate) fn commit_set(staged: Vec<Staged>) -> Result<()> {
    rename_set(staged, usize::MAX)
}

/// [`commit_set`], stopping as a killed process would after `stop_after` renames (the
/// rest stay staged on disk, the journal stays): the crash tests' way into the window.
fn rename_set(staged: Vec<Staged>, stop_after: usize) -> Result<()> {
    if staged.len() < 2 {
        return commit(staged);
    }
    let journal = journal_for(&staged[0].target);
    let absolute = |p: &Path| std::path::absolute(p).map_err(|e| Error::io(p, e));
    let renames = staged
        .iter()
        .map(|s| Ok((absolute(s.tmp.path())?, absolute(&s.target)?)))
        .collect::<Result<Vec<_>>>()?;
    let text = serde_json::to_vec(&Journal {
        format: JOURNAL_FORMAT.into(),
        renames,
    })
    .map_err(|e| Error::io(&journal, io::Error::other(e)))?;
    commit([stage(&journal, |w| w.write_all(&text))?])?;
    let mut dirs: Vec<PathBuf> = Vec::new();
    for (done, Staged { tmp, target }) in staged.into_iter().enumerate() {
        if done >= stop_after {
            // Keep the temporary, as a kill would.
            let _ = tmp.into_temp_path().keep();
            continue;
        }
        tmp.persist(&target)
            .map_err(|e| Error::io(&target, without_temporary_name(e.error)))?;
        let dir = directory_of(&target);
        if !dirs.contains(&dir) {
            dirs.push(dir);
        }
    }
    if stop_after != usize::MAX {
        return Ok(());
    }
    for dir in &dirs {
        sync_directory(dir);
    }
    fs::remove_file(&journal).map_err(|e| Error::io(&journal, e))?;
    sync_directory(&directory_of(&journal));
    Ok(())
}

/// Finishes a set of renames a killed process left half done: when the journal of the
/// set whose first file is `first_target` exists, renames each temporary it lists that is
/// still there over its target and removes the journal. Returns whether there was one.
/// Errors ([`Error::Input`], [`Error::Io`]) name the journal or the file.
pub(crate) fn finish_interrupted(first_target: &Path) -> Result<bool> {
    let journal = journal_for(first_target);
    let text = match fs::read(&journal) {
        Ok(t) => t,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(Error::io(&journal, e)),
    };
    let parsed: Journal = serde_json::from_slice(&text)
        .ok()
        .filter(|j: &Journal| j.format == JOURNAL_FORMAT)
        .ok_or_else(|| Error::Input {
            path: journal.clone(),
            message: "not a conegrid commit journal; remove it if you know where it came from"
                .into(),
        })?;
    // A damaged or planted journal must not move files about: every rename must be one
    // this module would have staged, a temporary named after its target beside it.
    if let Some((tmp, _)) = parsed
        .renames
        .iter()
        .find(|(tmp, target)| !is_temporary_of(tmp, target))
    {
        return Err(Error::Input {
            path: journal.clone(),
            message: format!(
                "lists {}, which is not a temporary of its target; nothing was renamed (remove the journal if you know where it came from)",
                tmp.display()
            ),
        });
    }
    let mut dirs: Vec<PathBuf> = Vec::new();
    for (tmp, target) in &parsed.renames {
        if fs::symlink_metadata(tmp).is_ok() {
            fs::rename(tmp, target).map_err(|e| Error::io(target, e))?;
        }
        let dir = directory_of(target);
        if !dirs.contains(&dir) {
            dirs.push(dir);
        }
    }
    for dir in &dirs {
        sync_directory(dir);
    }
    fs::remove_file(&journal).map_err(|e| Error::io(&journal, e))?;
    Ok(true)
}

/// Whether `name` is the file name of a temporary of a file named `target_name`:
/// `.NAME.XXXXXX.tmp`, tempfile's six random characters.
fn is_temporary_name(name: &std::ffi::OsStr, target_name: &std::ffi::OsStr) -> bool {
    let mut prefix = OsString::from(".");
    prefix.push(target_name);
    prefix.push(".");
    let (b, prefix) = (name.as_encoded_bytes(), prefix.as_encoded_bytes());
    b.len() == prefix.len() + 6 + 4 && b.starts_with(prefix) && b.ends_with(b".tmp")
}

/// Whether `tmp` is a temporary of `target` in `target`'s own folder.
fn is_temporary_of(tmp: &Path, target: &Path) -> bool {
    match (tmp.file_name(), target.file_name()) {
        (Some(t), Some(name)) => {
            directory_of(tmp) == directory_of(target) && is_temporary_name(t, name)
        }
        _ => false,
    }
}

/// Removes temporaries of `target` that a killed process left behind before it wrote a
/// journal (`.NAME.XXXXXX.tmp`, tempfile's six random characters). Best effort.
pub(crate) fn remove_stale_temporaries(target: &Path) {
    let Some(name) = target.file_name() else {
        return;
    };
    let Ok(entries) = fs::read_dir(directory_of(target)) else {
        return;
    };
    for entry in entries.flatten() {
        let stale = is_temporary_name(&entry.file_name(), name)
            && entry.file_type().is_ok_and(|t| t.is_file());
        if stale {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Files written as one set, for a caller outside the crate (`simulate`'s log and truth
/// maps): each is staged by [`FileSet::stage`], and [`FileSet::commit`] renames them all
/// through a journal (see the module docs). Dropping an uncommitted set deletes its
/// temporaries and changes no target.
#[derive(Debug, Default)]
pub struct FileSet {
    staged: Vec<Staged>,
}

impl FileSet {
    /// An empty set.
    pub fn new() -> FileSet {
        FileSet::default()
    }

    /// Checks, before anything is staged, that each target's directory exists and that no
    /// target is a directory; finishes an interrupted earlier write of the same set (its
    /// first target named first) and removes stale temporaries of these targets.
    pub fn prepare(targets: &[&Path]) -> Result<()> {
        if let Some(first) = targets.first() {
            finish_interrupted(first)?;
        }
        check_targets(targets)?;
        for t in targets {
            remove_stale_temporaries(t);
        }
        Ok(())
    }

    /// Writes one file's content to its temporary (see [`write_file`] for the errors).
    pub fn stage(
        &mut self,
        target: &Path,
        write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
    ) -> Result<()> {
        check_targets(&[target])?;
        self.staged.push(stage(target, write)?);
        Ok(())
    }

    /// Renames every staged file over its target, as one set.
    pub fn commit(self) -> Result<()> {
        commit_set(self.staged)
    }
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

    /// A set killed after any number of renames is finished by the next reader or
    /// writer: every target is then the new file, the journal and temporaries are gone.
    #[test]
    fn an_interrupted_set_is_finished_from_its_journal() {
        for stop_after in 0..=3 {
            let dir = tempfile::tempdir().unwrap();
            let targets: Vec<PathBuf> = ["m.pgm", "m.yaml", "m.npy"]
                .iter()
                .map(|n| dir.path().join(n))
                .collect();
            for t in &targets {
                write_file(t, |w| w.write_all(b"old")).unwrap();
            }
            let staged = targets
                .iter()
                .map(|t| stage(t, |w| w.write_all(b"new")).unwrap())
                .collect();
            rename_set(staged, stop_after).unwrap();
            let contents: Vec<Vec<u8>> = targets.iter().map(|t| fs::read(t).unwrap()).collect();
            let renamed = contents.iter().filter(|c| c.as_slice() == b"new").count();
            assert_eq!(renamed, stop_after, "a torn set, as a kill leaves it");
            assert!(journal_for(&targets[0]).is_file());
            assert!(finish_interrupted(&targets[0]).unwrap());
            for t in &targets {
                assert_eq!(fs::read(t).unwrap(), b"new", "{}", t.display());
            }
            assert_eq!(entries(dir.path()), ["m.npy", "m.pgm", "m.yaml"]);
            assert!(!finish_interrupted(&targets[0]).unwrap());
        }
        // Temporaries left before the journal are removed by the next writer.
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("m.pgm");
        let _ = stage(&target, |w| w.write_all(b"x"))
            .unwrap()
            .tmp
            .into_temp_path()
            .keep();
        fs::write(dir.path().join(".m.pgm.keepme"), b"not ours").unwrap();
        remove_stale_temporaries(&target);
        assert_eq!(entries(dir.path()), [".m.pgm.keepme"]);
    }

    /// tempfile adds its temporary's hidden name to the errors it returns; ours name the
    /// target's directory and keep the operating system's reason.
    #[test]
    fn errors_do_not_name_the_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("missing").join("m.pgm");
        let err = stage(&target, |w| w.write_all(b"x"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing: "), "{err}");
        assert!(!err.contains(".m.pgm"), "{err}");
        assert!(err.contains("os error"), "{err}");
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

    #[test]
    fn a_journal_that_names_anything_but_staged_temporaries_renames_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("m.pgm");
        let elsewhere = tempfile::tempdir().unwrap();
        let precious = elsewhere.path().join("precious");
        fs::write(&precious, b"keep").unwrap();
        let planted = Journal {
            format: JOURNAL_FORMAT.into(),
            renames: vec![
                (dir.path().join(".m.pgm.abcdef.tmp"), target.clone()),
                (precious.clone(), dir.path().join("m.yaml")),
            ],
        };
        fs::write(dir.path().join(".m.pgm.abcdef.tmp"), b"new").unwrap();
        fs::write(journal_for(&target), serde_json::to_vec(&planted).unwrap()).unwrap();
        let err = finish_interrupted(&target).unwrap_err().to_string();
        assert!(err.contains("not a temporary of its target"), "{err}");
        assert_eq!(fs::read(&precious).unwrap(), b"keep");
        assert!(!target.exists(), "not even the valid rename ran");
        // A temporary in another folder than its target is refused too.
        assert!(!is_temporary_of(
            &elsewhere.path().join(".m.pgm.abcdef.tmp"),
            &target
        ));
        assert!(is_temporary_of(
            &dir.path().join(".m.pgm.abcdef.tmp"),
            &target
        ));
    }
}
