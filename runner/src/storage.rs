//! The file system as softtrack uses it: bounded reads of whatever it is handed, atomic and
//! durable writes, and durable creation and renaming of folder entries.
//!
//! Reads: every file softtrack reads (experiment files and what they `extends`, CSVs,
//! journals, run.json, MCAP logs) goes through [`read`], which refuses anything that is not a
//! regular file (a FIFO would block forever, `/dev/zero` would never end) and anything larger
//! than its [`Limit`].
//!
//! Writes: a file's data is on disk after `fsync` of the file, but a new name in a folder is
//! only on disk after `fsync` of the folder. Every entry the run creates or renames is synced
//! in its folder, so after a power cut the folder holds what the journal says it holds.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// How large a file softtrack reads may be. The limits are far above anything a run writes
/// or a person types; they are there so that a wrong path fails at once instead of filling
/// memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// An experiment or protocol file, or a file it `extends`.
    Experiment,
    /// A CSV: a recorded demonstration, or a record for `identify`.
    Csv,
    /// A trial's MCAP log (an hour of a two-joint trial at 1 kHz is about 1 GiB).
    Log,
    /// run.json (about 1 KiB a case), read whole by `report`, `merge` and `export`. (A
    /// journal is read a line at a time, and a resume reads run.json as a stream: neither has
    /// a limit.)
    RunRecord,
    /// heartbeat.json.
    Small,
}

impl Limit {
    pub fn bytes(self) -> u64 {
        match self {
            Limit::Experiment => 4 << 20,
            Limit::Csv => 256 << 20,
            Limit::Log => 2 << 30,
            Limit::RunRecord => 1 << 30,
            Limit::Small => 64 << 10,
        }
    }

    fn what(self) -> &'static str {
        match self {
            Limit::Experiment => "an experiment file",
            Limit::Csv => "a CSV",
            Limit::Log => "a trial log",
            Limit::RunRecord => "a run folder's run.json",
            Limit::Small => "a heartbeat",
        }
    }
}

fn human(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 30 => format!("{:.1} GiB", b as f64 / f64::from(1u32 << 30)),
        b if b >= 1 << 20 => format!("{:.1} MiB", b as f64 / f64::from(1u32 << 20)),
        b if b >= 1 << 10 => format!("{:.1} KiB", b as f64 / 1024.0),
        b => format!("{b} bytes"),
    }
}

#[derive(Debug)]
pub enum ReadError {
    Io { path: String, source: std::io::Error },
    NotAFile { path: String, what: &'static str },
    TooLarge { path: String, size: u64, limit: Limit },
}

impl ReadError {
    pub fn is_not_found(&self) -> bool {
        matches!(self, ReadError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound)
    }

    pub fn path(&self) -> &str {
        match self {
            ReadError::Io { path, .. } | ReadError::NotAFile { path, .. } | ReadError::TooLarge { path, .. } => path,
        }
    }

    /// Why, without the path: for messages that name the file their own way.
    pub fn reason(&self) -> String {
        match self {
            ReadError::Io { source, .. } => source.to_string(),
            ReadError::NotAFile { what, .. } => format!("it is {what}, not a regular file"),
            ReadError::TooLarge { size, limit, .. } => {
                format!("it is {}, more than the {} that {} may be", human(*size), human(limit.bytes()), limit.what())
            }
        }
    }
}

impl std::fmt::Display for ReadError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot read {}: {}", self.path(), self.reason())
    }
}

impl std::error::Error for ReadError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ReadError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// What a file that is not a regular file is, in words.
fn kind_of(meta: &std::fs::Metadata) -> Option<&'static str> {
    let t = meta.file_type();
    if t.is_file() {
        return None;
    }
    if t.is_dir() {
        return Some("a folder");
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("a FIFO (named pipe)");
        }
        if t.is_char_device() {
            return Some("a character device");
        }
        if t.is_block_device() {
            return Some("a block device");
        }
        if t.is_socket() {
            return Some("a socket");
        }
    }
    Some("not a regular file")
}

/// Open `path` for reading if it is a regular file. The open itself does not block on a FIFO
/// (O_NONBLOCK), and the check is on the file opened, so nothing can swap it in between.
pub(crate) fn open_regular(path: &Path) -> Result<(File, u64), ReadError> {
    let shown = || path.display().to_string();
    let mut opts = std::fs::OpenOptions::new();
    opts.read(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.custom_flags(libc::O_NONBLOCK);
    }
    let file = opts.open(path).map_err(|source| ReadError::Io { path: shown(), source })?;
    let meta = file.metadata().map_err(|source| ReadError::Io { path: shown(), source })?;
    if let Some(what) = kind_of(&meta) {
        return Err(ReadError::NotAFile { path: shown(), what });
    }
    Ok((file, meta.len()))
}

/// The whole of `path`, if it is a regular file of at most `limit`.
pub(crate) fn read(path: &Path, limit: Limit) -> Result<Vec<u8>, ReadError> {
    let shown = || path.display().to_string();
    let (file, size) = open_regular(path)?;
    if size > limit.bytes() {
        return Err(ReadError::TooLarge { path: shown(), size, limit });
    }
    let mut bytes = Vec::with_capacity(size as usize);
    // A file that grows while it is read stops at the limit too.
    file.take(limit.bytes() + 1).read_to_end(&mut bytes).map_err(|source| ReadError::Io { path: shown(), source })?;
    if bytes.len() as u64 > limit.bytes() {
        return Err(ReadError::TooLarge { path: shown(), size: bytes.len() as u64, limit });
    }
    Ok(bytes)
}

/// [`read`] as UTF-8 text.
pub(crate) fn read_text(path: &Path, limit: Limit) -> Result<String, ReadError> {
    String::from_utf8(read(path, limit)?).map_err(|e| ReadError::Io {
        path: path.display().to_string(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not UTF-8 text: {e}")),
    })
}

/// A file a plan was made from (an experiment file, what it `extends`, a CSV), as it was
/// read: its path as given, and the SHA-256 of the bytes read, so that what ran can be told
/// apart from what the file holds later.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Input {
    pub path: PathBuf,
    /// Lowercase hex, as `sha256sum` prints it.
    pub sha256: String,
    /// The id git gives these bytes as a blob (`git hash-object`), to tell whether the file
    /// is the one its repository's commit holds.
    pub git_blob: String,
}

impl Input {
    fn of(path: &Path, bytes: &[u8]) -> Input {
        use sha2::Digest;
        let digest = sha2::Sha256::digest(bytes);
        let sha256 = digest.iter().fold(String::with_capacity(64), |mut s, b| {
            use std::fmt::Write;
            let _ = write!(s, "{b:02x}");
            s
        });
        let git_blob = gix::objs::compute_hash(gix::hash::Kind::Sha1, gix::objs::Kind::Blob, bytes)
            .map(|id| id.to_string())
            .unwrap_or_default();
        Input { path: path.to_path_buf(), sha256, git_blob }
    }
}

/// [`read_text`] of an input of the plan, and its [`Input`] record, of the same bytes.
pub(crate) fn read_input(path: &Path, limit: Limit) -> Result<(String, Input), ReadError> {
    let text = read_text(path, limit)?;
    let input = Input::of(path, text.as_bytes());
    Ok((text, input))
}

/// A write that failed: the file and the OS's reason.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct WriteError {
    pub path: String,
    #[source]
    pub source: std::io::Error,
}

impl WriteError {
    pub fn new(path: &Path, source: std::io::Error) -> WriteError {
        WriteError { path: path.display().to_string(), source }
    }
}

/// Sync the folder `dir`, so that the entries created or renamed in it survive a power cut.
pub(crate) fn sync_dir(dir: &Path) -> Result<(), WriteError> {
    // Opening a folder for reading and syncing it is what POSIX offers; on Windows folders
    // cannot be opened this way, and NTFS journals its metadata anyway.
    if cfg!(windows) {
        return Ok(());
    }
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| WriteError::new(dir, e))
}

/// Sync the data of the closed files `files`, all in the folder `dir`. On Linux a group of
/// more than a few is synced with one `syncfs` on the folder, which writes back the file
/// system's dirty data in one pass and commits its journal once (per-file syncs commit it once
/// a file: 0.3 ms each here, which made a sweep of short trials wait on the disk); elsewhere,
/// and for a few, each file is opened and synced. No file is held open meanwhile, so a group
/// of any size needs no more than one descriptor.
pub(crate) fn sync_files(dir: &Path, files: &[PathBuf]) -> Result<(), WriteError> {
    #[cfg(target_os = "linux")]
    if files.len() > 4 {
        use std::os::fd::AsRawFd;
        let folder = File::open(dir).map_err(|e| WriteError::new(dir, e))?;
        // SAFETY: syncfs only reads the descriptor, which `folder` keeps open.
        return match unsafe { libc::syncfs(folder.as_raw_fd()) } {
            0 => Ok(()),
            _ => Err(WriteError::new(&files[0], std::io::Error::last_os_error())),
        };
    }
    files.iter().try_for_each(|path| {
        // A file is synced through any descriptor of it; write access is what some systems
        // ask of fsync.
        let f = std::fs::OpenOptions::new().write(true).open(path).map_err(|e| WriteError::new(path, e))?;
        f.sync_data().map_err(|e| WriteError::new(path, e))
    })
}

fn parent(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Create the folder `dir` (its parent exists) and make its name durable.
pub(crate) fn create_dir(dir: &Path) -> Result<(), WriteError> {
    std::fs::create_dir(dir).map_err(|e| WriteError::new(dir, e))?;
    sync_dir(parent(dir))
}

/// Rename `from` to `to` and make both folders' entries durable.
pub(crate) fn rename(from: &Path, to: &Path) -> Result<(), WriteError> {
    std::fs::rename(from, to).map_err(|e| WriteError::new(from, e))?;
    sync_dir(parent(to))?;
    if parent(from) != parent(to) { sync_dir(parent(from)) } else { Ok(()) }
}

/// Write `contents` to `path` atomically and durably.
pub(crate) fn write_atomic(path: &Path, contents: &str) -> Result<(), WriteError> {
    write_atomic_with(path, |w| w.write_all(contents.as_bytes()))
}

/// Write what `write` writes to a temporary name, sync it, rename it over `path` and sync
/// the folder: a reader sees the old file or the new one, never half of one, and after a
/// power cut the new one is there. Streamed through a buffer rather than built in memory.
/// `write` gets the buffer itself, not a `dyn Write`: a table of 10⁵ cases is hundreds of
/// millions of small writes, and through a `dyn Write` each is a call that cannot inline.
pub(crate) fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<File>) -> std::io::Result<()>,
) -> Result<(), WriteError> {
    let tmp = temporary(path);
    let result = (|| {
        let mut w = std::io::BufWriter::new(File::create(&tmp).map_err(|e| WriteError::new(&tmp, e))?);
        write(&mut w).map_err(|e| WriteError::new(path, e))?;
        let f = w.into_inner().map_err(|e| WriteError::new(path, e.into_error()))?;
        f.sync_all().map_err(|e| WriteError::new(path, e))
    })();
    if let Err(e) = result {
        // Nothing half-written is left behind under any name.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| WriteError::new(path, e))?;
    sync_dir(parent(path))
}

/// `summary.json` → `summary.json.tmp`.
fn temporary(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("softtrack-storage-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_file_over_its_limit_is_refused_with_both_sizes() {
        let d = dir("limit");
        let path = d.join("big.toml");
        std::fs::write(&path, vec![b'#'; (Limit::Experiment.bytes() + 1) as usize]).unwrap();
        let e = read(&path, Limit::Experiment).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "cannot read {}: it is 4.0 MiB, more than the 4.0 MiB that an experiment file may be",
                path.display()
            )
        );
        std::fs::write(&path, "a = 1\n").unwrap();
        assert_eq!(read_text(&path, Limit::Experiment).unwrap(), "a = 1\n");
        // As `git hash-object` and `sha256sum` print them for the same bytes.
        let (_, input) = read_input(&path, Limit::Experiment).unwrap();
        assert_eq!(input.git_blob, "1337a530cbc1bd7d20aee2d80f1f174a9182417d");
        assert_eq!(input.sha256, "cb78bd8a17f7b751fe0d4663366dcbc257204033ef7ddd64b1f2969573b5b2e2");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_and_a_device_are_refused_without_blocking() {
        let d = dir("fifo");
        let fifo = d.join("pipe.toml");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read(&fifo, Limit::Experiment).unwrap_err().to_string();
        assert!(e.ends_with("it is a FIFO (named pipe), not a regular file"), "{e}");
        let e = read(Path::new("/dev/zero"), Limit::Experiment).unwrap_err().to_string();
        assert_eq!(e, "cannot read /dev/zero: it is a character device, not a regular file");
        let e = read(&d, Limit::Experiment).unwrap_err().to_string();
        assert!(e.ends_with("it is a folder, not a regular file"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_failed_atomic_write_leaves_the_old_file_and_no_temporary() {
        let d = dir("atomic");
        let path = d.join("summary.json");
        write_atomic(&path, "old").unwrap();
        let e = write_atomic_with(&path, |_| Err(std::io::Error::other("disk full"))).unwrap_err();
        assert_eq!(e.to_string(), format!("cannot write {}: disk full", path.display()));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert_eq!(std::fs::read_dir(&d).unwrap().count(), 1);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
