//! All-or-nothing outputs: a file, a set of files, or a directory of files appears complete
//! or not at all.
//!
//! - [`write_atomically`]: one file, through a temporary file in the same directory, flushed
//!   and renamed over the target.
//! - [`write_files_atomically`]: several files (`quantize --out M --constants C`): every file
//!   is staged as a temporary next to its target first; only when all are written are they
//!   renamed into place.
//! - [`StagedDir`]: a directory of outputs (`demo --out DIR`, `scene --out DIR`): the files are
//!   written into a staging directory (next to `DIR` when it does not exist yet, inside it when
//!   it does) and moved into `DIR` by [`StagedDir::commit`]; dropped without a commit, the
//!   staging directory and any parent directories it created are removed.
//!
//! Temporary names are `.{name}.{pid}-{n}.tmp` with `name` cut to [`TEMP_NAME_PREFIX`] bytes,
//! so a legal 255-byte file name still has a legal temporary name.
//!
//! Symbolic links: an output path whose last component is a symbolic link is refused (the
//! link is neither replaced nor written through): a link planted where a tool writes its
//! output could otherwise redirect the write anywhere the user can write. Links in the parent
//! directories are followed as usual.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::{Error, Result};

/// Distinguishes temporary files of concurrent writes within one process.
static TEMP_COUNTER: AtomicUsize = AtomicUsize::new(0);

/// Most bytes of the target's name kept in a temporary name (the rest of the temporary name
/// is at most 45 bytes, so it stays within the usual 255-byte limit).
pub const TEMP_NAME_PREFIX: usize = 200;

/// A fresh temporary name for `name`: `.{name}.{pid}-{n}.tmp`, `name` cut to
/// [`TEMP_NAME_PREFIX`] bytes at a character boundary.
pub fn temp_name(name: &std::ffi::OsStr) -> OsString {
    let full = name.to_string_lossy();
    let mut cut = full.len().min(TEMP_NAME_PREFIX);
    while !full.is_char_boundary(cut) {
        cut -= 1;
    }
    OsString::from(format!(
        ".{}.{}-{}.tmp",
        &full[..cut],
        std::process::id(),
        TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ))
}

/// Errors if `path` itself is a symbolic link (see the module doc).
pub fn refuse_symlink(path: &Path) -> Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => Err(Error::invalid(format!(
            "{}: is a symbolic link; outputs are not written through links (give the real path)",
            path.display()
        ))),
        _ => Ok(()),
    }
}

fn split(path: &Path) -> Result<(&Path, &std::ffi::OsStr)> {
    let name = path
        .file_name()
        .ok_or_else(|| Error::invalid(format!("{}: not a file path", path.display())))?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Ok((dir, name))
}

/// Writes `bytes` to a fresh temporary file next to `path` and returns its name.
fn stage(path: &Path, bytes: &[u8]) -> Result<PathBuf> {
    refuse_symlink(path)?;
    if path.is_dir() {
        return Err(Error::invalid(format!(
            "{}: is a directory, not a file",
            path.display()
        )));
    }
    let (dir, name) = split(path)?;
    let tmp = dir.join(temp_name(name));
    let written = (|| {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)?;
        std::io::Write::write_all(&mut f, bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(tmp)
}

/// Writes `bytes` to `path` without ever leaving a half-written file there: the bytes go to a
/// fresh temporary file in the same directory, are flushed to disk, and the temporary is
/// renamed over `path` (atomic on one file system). On any failure the temporary is removed
/// and `path` is untouched. A `path` that is a symbolic link is refused.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_files_atomically(&[(path, bytes)])
}

/// Writes every `(path, bytes)` or none: all are staged as temporaries next to their targets
/// (and flushed) before the first is renamed into place. A failure while staging removes every
/// temporary and leaves every target untouched. (A rename failing after the first rename, on
/// one file system right after the temporary was created there, would leave the earlier
/// targets replaced; the remaining temporaries are removed.)
pub fn write_files_atomically(files: &[(&Path, &[u8])]) -> Result<()> {
    for (p, _) in files {
        refuse_symlink(p)?;
    }
    let mut staged: Vec<(PathBuf, &Path)> = Vec::with_capacity(files.len());
    for (p, bytes) in files {
        match stage(p, bytes) {
            Ok(tmp) => staged.push((tmp, p)),
            Err(e) => {
                for (tmp, _) in &staged {
                    let _ = std::fs::remove_file(tmp);
                }
                return Err(e);
            }
        }
    }
    for (k, (tmp, p)) in staged.iter().enumerate() {
        if let Err(e) = std::fs::rename(tmp, p) {
            for (t, _) in &staged[k..] {
                let _ = std::fs::remove_file(t);
            }
            return Err(Error::io(*p, e));
        }
    }
    Ok(())
}

/// A directory of outputs written all or nothing (see the module doc).
#[derive(Debug)]
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    /// The staging directory is inside an existing target (else next to a new one).
    inside: bool,
    /// Parent directories created for a new target, outermost first.
    created: Vec<PathBuf>,
    committed: bool,
}

impl StagedDir {
    /// Prepares a staging directory for `target` (a directory, existing or not; a symbolic
    /// link or a file there is refused). Missing parent directories are created, and removed
    /// again if the staging is dropped without a commit.
    pub fn new(target: &Path) -> Result<Self> {
        refuse_symlink(target)?;
        let io = |e| Error::io(target, e);
        if target.exists() {
            if !target.is_dir() {
                return Err(Error::invalid(format!(
                    "{}: exists and is not a directory",
                    target.display()
                )));
            }
            let staging = target.join(temp_name(std::ffi::OsStr::new("quadbev-out")));
            std::fs::create_dir(&staging).map_err(io)?;
            return Ok(Self {
                target: target.to_path_buf(),
                staging,
                inside: true,
                created: Vec::new(),
                committed: false,
            });
        }
        let (dir, name) = split(target)?;
        let mut missing = Vec::new();
        let mut d = dir;
        while !d.as_os_str().is_empty() && !d.exists() {
            missing.push(d.to_path_buf());
            match d.parent() {
                Some(p) => d = p,
                None => break,
            }
        }
        missing.reverse();
        let mut me = Self {
            target: target.to_path_buf(),
            staging: dir.join(temp_name(name)),
            inside: false,
            created: Vec::new(),
            committed: false,
        };
        for m in missing {
            std::fs::create_dir(&m).map_err(|e| Error::io(&m, e))?;
            me.created.push(m);
        }
        std::fs::create_dir(&me.staging).map_err(io)?;
        Ok(me)
    }

    /// Where to write the outputs now.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The final path of `staged`, a path under [`StagedDir::path`].
    pub fn final_path(&self, staged: &Path) -> PathBuf {
        match staged.strip_prefix(&self.staging) {
            Ok(rel) => self.target.join(rel),
            Err(_) => staged.to_path_buf(),
        }
    }

    /// Moves every staged file into the target: a new target is the staging directory renamed;
    /// into an existing one each file is renamed (replacing a file of the same name, never a
    /// directory or a link's target).
    pub fn commit(mut self) -> Result<()> {
        if !self.inside {
            std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
            self.committed = true;
            return Ok(());
        }
        let entries: Vec<PathBuf> = std::fs::read_dir(&self.staging)
            .and_then(|d| d.map(|e| e.map(|e| e.path())).collect())
            .map_err(|e| Error::io(&self.staging, e))?;
        for p in &entries {
            let dst = self.final_path(p);
            if dst.is_dir() && !dst.is_symlink() {
                return Err(Error::invalid(format!(
                    "{}: is a directory, cannot replace it with an output file",
                    dst.display()
                )));
            }
        }
        for p in &entries {
            let dst = self.final_path(p);
            std::fs::rename(p, &dst).map_err(|e| Error::io(&dst, e))?;
        }
        std::fs::remove_dir(&self.staging).map_err(|e| Error::io(&self.staging, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if self.committed {
            return;
        }
        let _ = std::fs::remove_dir_all(&self.staging);
        for d in self.created.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("qb-atomic-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn temporary_names_stay_within_255_bytes() {
        let long = "x".repeat(255);
        assert!(temp_name(std::ffi::OsStr::new(&long)).len() <= 255);
        let wide = "\u{00e9}".repeat(127); // 254 bytes, two per character
        let t = temp_name(std::ffi::OsStr::new(&wide));
        assert!(t.len() <= 255 && t.to_str().is_some());
        let dir = temp_dir("long");
        let p = dir.join("a".repeat(250));
        write_atomically(&p, b"ok").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"ok");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_set_of_files_is_written_all_or_nothing() {
        let dir = temp_dir("set");
        let a = dir.join("m.qbev");
        let missing = dir.join("missing/dir/arena.rs");
        let e = write_files_atomically(&[(&a, b"blob"), (&missing, b"consts")]).unwrap_err();
        assert!(e.to_string().contains("missing/dir"), "{e}");
        assert!(names(&dir).is_empty(), "{:?}", names(&dir));
        let b = dir.join("arena.rs");
        write_files_atomically(&[(&a, b"blob"), (&b, b"consts")]).unwrap();
        assert_eq!(names(&dir), ["arena.rs", "m.qbev"]);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    #[cfg(unix)]
    fn symlinked_outputs_are_refused_and_the_link_kept() {
        let dir = temp_dir("link");
        let real = dir.join("real.bin");
        std::fs::write(&real, b"old").unwrap();
        let link = dir.join("link.bin");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let e = write_atomically(&link, b"new").unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read(&real).unwrap(), b"old");
        let ldir = dir.join("outdir");
        std::os::unix::fs::symlink(&dir, &ldir).unwrap();
        let e = StagedDir::new(&ldir).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_staged_directory_appears_only_on_commit() {
        let dir = temp_dir("staged");
        // A new target under missing parents: nothing is left when dropped.
        let target = dir.join("a/b/out");
        {
            let s = StagedDir::new(&target).unwrap();
            std::fs::write(s.path().join("one.txt"), b"1").unwrap();
            assert!(!target.exists());
        }
        assert!(names(&dir).is_empty(), "{:?}", names(&dir));
        let s = StagedDir::new(&target).unwrap();
        let f = s.path().join("one.txt");
        std::fs::write(&f, b"1").unwrap();
        assert_eq!(s.final_path(&f), target.join("one.txt"));
        s.commit().unwrap();
        assert_eq!(names(&target), ["one.txt"]);
        // An existing target: its other files stay, staged ones replace theirs on commit only.
        std::fs::write(target.join("keep.txt"), b"k").unwrap();
        {
            let s = StagedDir::new(&target).unwrap();
            std::fs::write(s.path().join("one.txt"), b"2").unwrap();
        }
        assert_eq!(names(&target), ["keep.txt", "one.txt"]);
        assert_eq!(std::fs::read(target.join("one.txt")).unwrap(), b"1");
        let s = StagedDir::new(&target).unwrap();
        std::fs::write(s.path().join("one.txt"), b"2").unwrap();
        s.commit().unwrap();
        assert_eq!(names(&target), ["keep.txt", "one.txt"]);
        assert_eq!(std::fs::read(target.join("one.txt")).unwrap(), b"2");
        // A file where the directory should be.
        let e = StagedDir::new(&target.join("keep.txt")).unwrap_err();
        assert!(e.to_string().contains("not a directory"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
