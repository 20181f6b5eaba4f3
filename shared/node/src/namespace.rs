//! Who owns an iceoryx2 prefix: the lock a supervisor takes before it
//! touches anything of its set's namespace, what it records there, and the
//! cleanup after its run or after a run whose supervisor died.
//!
//! - **The key is the prefix.** iceoryx2's shared memory is named
//!   `/dev/shm/<prefix>…` whatever the root (measured here: one prefix
//!   with two roots makes the same shm names and one `global_mgmt`), so
//!   two runs with one prefix share a namespace even with two roots, and a
//!   cleanup by one removes the other's memory. Different prefixes never
//!   meet, also in one root: every root entry carries the prefix, and node
//!   directories are named by unique node ids.
//! - **The lock** is `/dev/shm/<prefix>rig.lock`, `flock`ed for the whole
//!   run. The kernel drops it when its holder dies, however it dies, so a
//!   run after a killed supervisor finds it free. The file is opened
//!   close-on-exec: the set's processes do not hold it.
//! - **The record** in the lock file: the holder's pid, its root, the
//!   directories it will have created, and the processes it started (pid
//!   and start time, so a reused pid is not mistaken for one of them). A
//!   run refused by the lock reads the holder's pid from it; a run that
//!   finds the lock free and a record in the file knows what the dead run
//!   left: it waits for that run's processes to exit (they get SIGTERM
//!   when their supervisor dies, `PR_SET_PDEATHSIG`), then removes the dead
//!   run's iceoryx2 entries and directories, and says what it cleaned.
//! - **The cleanup** removes the entries iceoryx2 made for the prefix
//!   ([`IpcSettings::remove_files`]) and the directories the record says
//!   the run created, once empty: never another file, never a directory
//!   someone else made.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::ipc::{self, IpcError, IpcSettings, Removed, SHM_DIR};

/// How long a run waits for the processes of a dead run on its prefix to
/// exit. They get SIGTERM the moment their supervisor dies and need a tick
/// or two, and the logger its file's close.
pub const STALE_EXIT_TIMEOUT: Duration = Duration::from_secs(10);

/// The first line of a lock file: what wrote it.
const MAGIC: &str = "rigstack ipc namespace lock";

#[derive(Debug, Error)]
pub enum NamespaceError {
    #[error(
        "--ipc-prefix {prefix} is in use by the run of supervisor pid {}: {} is locked; \
         nothing was touched (another prefix, or wait for that run to end)",
        holder.map_or_else(|| "unknown".to_owned(), |p| p.to_string()),
        lock.display()
    )]
    InUse {
        prefix: String,
        holder: Option<u32>,
        lock: PathBuf,
    },
    #[error(
        "--ipc-prefix {prefix}: the supervisor of an earlier run (pid {supervisor}) is gone, but its \
         processes {still_running:?} still run after {STALE_EXIT_TIMEOUT:?}; stop them first \
         (nothing was removed)"
    )]
    StaleProcessesAlive {
        prefix: String,
        supervisor: u32,
        still_running: Vec<(u32, String)>,
    },
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("{what} {}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl NamespaceError {
    /// The operator's input (the prefix or root chosen) is the problem:
    /// another run holds the prefix, or it is not a valid name.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            NamespaceError::InUse { .. } | NamespaceError::Ipc(IpcError::Name(_))
        )
    }
}

fn io_error(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> NamespaceError {
    let path = path.to_owned();
    move |source| NamespaceError::Io { what, path, source }
}

/// A process the holder started.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Started {
    pid: u32,
    /// Field 22 of /proc/PID/stat: tells a reused pid apart.
    start_ticks: u64,
    name: String,
}

/// What a holder writes into its lock file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
struct Record {
    pid: u32,
    root: String,
    /// Directories that did not exist when the lock was taken: the root
    /// (and its missing parents), and iceoryx2's service and node
    /// directories under it.
    created: Vec<PathBuf>,
    started: Vec<Started>,
}

impl Record {
    fn to_text(&self) -> String {
        let mut text = format!("{MAGIC}\npid {}\nroot {}\n", self.pid, self.root);
        for dir in &self.created {
            text.push_str(&format!("created {}\n", dir.display()));
        }
        for s in &self.started {
            text.push_str(&format!("started {} {} {}\n", s.pid, s.start_ticks, s.name));
        }
        text
    }

    /// None for an empty or foreign file; lines it does not know are skipped.
    fn parse(text: &str) -> Option<Record> {
        let mut lines = text.lines();
        if lines.next()? != MAGIC {
            return None;
        }
        let mut record = Record::default();
        for line in lines {
            let (key, value) = line.split_once(' ').unwrap_or((line, ""));
            match key {
                "pid" => record.pid = value.parse().ok()?,
                "root" => record.root = value.to_owned(),
                "created" => record.created.push(PathBuf::from(value)),
                "started" => {
                    let mut fields = value.splitn(3, ' ');
                    let pid = fields.next().and_then(|f| f.parse().ok());
                    let start = fields.next().and_then(|f| f.parse().ok());
                    if let (Some(pid), Some(start_ticks)) = (pid, start) {
                        record.started.push(Started {
                            pid,
                            start_ticks,
                            name: fields.next().unwrap_or("").to_owned(),
                        });
                    }
                }
                _ => {}
            }
        }
        (record.pid != 0).then_some(record)
    }
}

/// What a run cleaned up after a run on its prefix whose supervisor died.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StaleRun {
    /// The dead supervisor.
    pub supervisor: u32,
    pub root: String,
    /// Its processes that were still exiting when the lock was taken, and
    /// were waited for.
    pub waited_for: Vec<(u32, String)>,
    pub dead_nodes: usize,
    pub removed: Removed,
}

impl std::fmt::Display for StaleRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cleaned up after the run of supervisor pid {} on this prefix (root {}), which died: ",
            self.supervisor, self.root
        )?;
        if !self.waited_for.is_empty() {
            let names: Vec<String> = self
                .waited_for
                .iter()
                .map(|(pid, name)| format!("{name} (pid {pid})"))
                .collect();
            write!(f, "waited for {} to exit; ", names.join(", "))?;
        }
        write!(
            f,
            "removed {} dead iceoryx2 nodes, {}",
            self.dead_nodes, self.removed
        )
    }
}

/// The namespace a run holds: the lock, released (with the cleanup) by
/// [`IpcNamespace::release`] or on drop.
#[derive(Debug)]
pub struct IpcNamespace {
    settings: IpcSettings,
    lock_path: PathBuf,
    /// Holds the `flock`.
    file: File,
    record: Record,
    released: bool,
}

/// A taken namespace, and what was cleaned on the way.
#[derive(Debug)]
pub struct Claim {
    pub namespace: IpcNamespace,
    /// The dead run found on the prefix, and what of it was removed.
    pub stale_run: Option<StaleRun>,
    /// Dead nodes of the root removed that no record named (a crash of a
    /// process outside a supervised run).
    pub dead_nodes: usize,
}

/// The lock file of a prefix.
pub fn lock_path(prefix: &str) -> PathBuf {
    Path::new(SHM_DIR).join(format!("{prefix}rig.lock"))
}

impl IpcNamespace {
    /// Takes the prefix: refuses if a live run holds it (touching nothing),
    /// else cleans what a dead run on it left, and records this run.
    pub fn claim(settings: &IpcSettings) -> Result<Claim, NamespaceError> {
        // A prefix iceoryx2 refuses is refused before a file is named by it.
        settings.config()?;
        let lock_path = lock_path(&settings.prefix);
        let file = lock(&lock_path, &settings.prefix)?;
        let mut namespace = IpcNamespace {
            settings: settings.clone(),
            lock_path,
            file,
            record: Record {
                pid: std::process::id(),
                root: settings.root.clone(),
                created: Vec::new(),
                started: Vec::new(),
            },
            released: false,
        };
        let previous = namespace.read_record()?;
        let stale_run = match previous {
            Some(previous) => Some(namespace.clean_stale(&previous)?),
            None => None,
        };
        // Before iceoryx2 looks at the root (it may make directories).
        namespace.record.created = missing_dirs(settings)?;
        // Dead nodes no record knows of: they hold ports a new process
        // would need.
        let dead_nodes = ipc::cleanup_dead_nodes(settings)?;
        namespace.write_record()?;
        Ok(Claim {
            namespace,
            stale_run,
            dead_nodes,
        })
    }

    pub fn settings(&self) -> &IpcSettings {
        &self.settings
    }

    pub fn lock_path(&self) -> &Path {
        &self.lock_path
    }

    /// Records a process this run started, so that a run after this one's
    /// supervisor died waits for it to exit.
    pub fn record_started(&mut self, pid: u32, name: &str) -> Result<(), NamespaceError> {
        let Some(start_ticks) = start_ticks(pid) else {
            // Gone already: nothing to wait for.
            return Ok(());
        };
        self.record
            .started
            .retain(|s| is_running(s.pid, s.start_ticks));
        self.record.started.push(Started {
            pid,
            start_ticks,
            name: name.replace('\n', " "),
        });
        self.write_record()
    }

    /// Removes this run's iceoryx2 entries and the directories it created
    /// (once empty), then the lock. Call it once the run's processes are
    /// gone and its own nodes dropped.
    pub fn release(mut self) -> Removed {
        self.release_inner()
    }

    fn release_inner(&mut self) -> Removed {
        if self.released {
            return Removed::default();
        }
        self.released = true;
        let mut removed = self.settings.remove_files();
        removed.dirs += remove_empty_dirs(&self.record.created);
        // Unlinked while still locked: a run that opened it meanwhile sees
        // that the path no longer names its file and opens it again.
        let _ = std::fs::remove_file(&self.lock_path);
        removed
    }

    fn read_record(&mut self) -> Result<Option<Record>, NamespaceError> {
        let mut text = String::new();
        self.file
            .seek(SeekFrom::Start(0))
            .and_then(|_| self.file.read_to_string(&mut text))
            .map_err(io_error("reading", &self.lock_path))?;
        Ok(Record::parse(&text))
    }

    fn write_record(&mut self) -> Result<(), NamespaceError> {
        let text = self.record.to_text();
        let file = &mut self.file;
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(text.as_bytes()))
            .map_err(io_error("writing", &self.lock_path))
    }

    /// The run in `previous` held this prefix and died (its lock is free):
    /// wait for its processes, then remove what it left.
    fn clean_stale(&self, previous: &Record) -> Result<StaleRun, NamespaceError> {
        let waited_for: Vec<(u32, String)> = previous
            .started
            .iter()
            .filter(|s| is_running(s.pid, s.start_ticks))
            .map(|s| (s.pid, s.name.clone()))
            .collect();
        let deadline = Instant::now() + STALE_EXIT_TIMEOUT;
        loop {
            let still_running: Vec<(u32, String)> = previous
                .started
                .iter()
                .filter(|s| is_running(s.pid, s.start_ticks))
                .map(|s| (s.pid, s.name.clone()))
                .collect();
            if still_running.is_empty() {
                break;
            }
            if Instant::now() >= deadline {
                return Err(NamespaceError::StaleProcessesAlive {
                    prefix: self.settings.prefix.clone(),
                    supervisor: previous.pid,
                    still_running,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let stale = IpcSettings {
            prefix: self.settings.prefix.clone(),
            root: previous.root.clone(),
        };
        let dead_nodes = ipc::cleanup_dead_nodes(&stale).unwrap_or(0);
        let mut removed = stale.remove_files();
        removed.dirs += remove_empty_dirs(&previous.created);
        Ok(StaleRun {
            supervisor: previous.pid,
            root: previous.root.clone(),
            waited_for,
            dead_nodes,
            removed,
        })
    }
}

impl Drop for IpcNamespace {
    fn drop(&mut self) {
        self.release_inner();
    }
}

/// Opens and locks `path`, again if it was unlinked and replaced between
/// the open and the lock (its holder released it meanwhile).
fn lock(path: &Path, prefix: &str) -> Result<File, NamespaceError> {
    loop {
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o644)
            .open(path)
            .map_err(io_error("opening the lock", path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(NamespaceError::InUse {
                    prefix: prefix.to_owned(),
                    holder: holder_pid(path),
                    lock: path.to_owned(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io_error("locking", path)(e)),
        }
        let ours = file.metadata().map_err(io_error("inspecting", path))?;
        match std::fs::metadata(path) {
            Ok(named) if named.dev() == ours.dev() && named.ino() == ours.ino() => return Ok(file),
            _ => continue,
        }
    }
}

/// The pid a holder wrote; it writes right after it locks, so a refused run
/// reads again for a moment before it gives up on the name.
fn holder_pid(path: &Path) -> Option<u32> {
    for _ in 0..20 {
        if let Some(record) = std::fs::read_to_string(path)
            .ok()
            .as_deref()
            .and_then(Record::parse)
        {
            return Some(record.pid);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// The directories of the namespace that do not exist yet: the root and its
/// missing parents, iceoryx2's service and node directories.
fn missing_dirs(settings: &IpcSettings) -> Result<Vec<PathBuf>, NamespaceError> {
    let root = PathBuf::from(&settings.root);
    let (service_dir, node_dir) = ipc::iceoryx2_dirs(settings)?;
    let mut dirs = vec![service_dir, node_dir];
    let mut dir = Some(root.as_path());
    while let Some(d) = dir.filter(|d| !d.as_os_str().is_empty()) {
        dirs.push(d.to_owned());
        dir = d.parent();
    }
    dirs.retain(|d| !d.exists());
    Ok(dirs)
}

/// Removes those of `dirs` that are empty, deepest first; returns how many.
fn remove_empty_dirs(dirs: &[PathBuf]) -> usize {
    let mut dirs = dirs.to_vec();
    dirs.sort_by_key(|d| std::cmp::Reverse(d.components().count()));
    dirs.iter()
        .filter(|d| std::fs::remove_dir(d).is_ok())
        .count()
}

/// The start time of process `pid` (field 22 of /proc/PID/stat), None if it
/// is gone or a zombie.
fn start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces: fields count from its ')'.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    let state = fields.next()?;
    if state == "Z" || state == "X" {
        return None;
    }
    // After the state (field 3), field 22 is the 19th.
    fields.nth(18)?.parse().ok()
}

fn is_running(pid: u32, start: u64) -> bool {
    start_ticks(pid) == Some(start)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(tag: &str) -> IpcSettings {
        let id = format!("ns{tag}{}", std::process::id());
        IpcSettings {
            prefix: format!("{id}_"),
            root: format!("/tmp/{id}/"),
        }
    }

    #[test]
    fn a_record_reads_back_as_written() {
        let record = Record {
            pid: 42,
            root: "/tmp/p 1/".to_owned(),
            created: vec![PathBuf::from("/tmp/p 1"), PathBuf::from("/tmp/p 1/nodes")],
            started: vec![Started {
                pid: 43,
                start_ticks: 99,
                name: "brake slot 1".to_owned(),
            }],
        };
        assert_eq!(Record::parse(&record.to_text()), Some(record));
        assert_eq!(Record::parse(""), None, "a fresh lock file");
        assert_eq!(Record::parse("something else\npid 3\n"), None);
    }

    #[test]
    fn this_process_is_running_and_a_changed_start_time_is_another_process() {
        let me = std::process::id();
        let start = start_ticks(me).expect("this process has a stat");
        assert!(is_running(me, start));
        assert!(!is_running(me, start + 1), "a reused pid");
    }

    #[test]
    fn a_claimed_prefix_is_refused_with_the_holders_pid_until_it_is_released() {
        let s = settings("a");
        let claim = IpcNamespace::claim(&s).expect("free");
        assert!(claim.stale_run.is_none());
        // flock is per open file: a second open in this process conflicts too.
        match IpcNamespace::claim(&s) {
            Err(NamespaceError::InUse { holder, .. }) => {
                assert_eq!(holder, Some(std::process::id()));
            }
            other => panic!("expected InUse, got {other:?}"),
        }
        let lock = claim.namespace.lock_path().to_owned();
        claim.namespace.release();
        assert!(!lock.exists(), "the lock file goes with the release");
        assert!(!Path::new(&s.root).exists(), "the root was never made");
        IpcNamespace::claim(&s)
            .expect("free again")
            .namespace
            .release();
    }

    #[test]
    fn a_record_left_by_a_dead_holder_is_cleaned_up_and_reported() {
        let s = settings("b");
        let root = PathBuf::from(&s.root);
        std::fs::create_dir_all(root.join("nodes")).expect("root");
        let foreign = root.join("notes.txt");
        std::fs::write(&foreign, "keep").expect("foreign file");
        let ours = root.join(format!("{}1234.event", s.prefix));
        std::fs::write(&ours, "").expect("an iceoryx2 entry");
        // A holder that died: its pid is not ours, its lock is free.
        let dead = Record {
            pid: 1,
            root: s.root.clone(),
            created: vec![root.join("nodes")],
            started: vec![],
        };
        std::fs::write(lock_path(&s.prefix), dead.to_text()).expect("record");
        let claim = IpcNamespace::claim(&s).expect("the lock is free");
        let stale = claim.stale_run.clone().expect("the dead run is reported");
        assert_eq!(stale.supervisor, 1);
        assert_eq!(stale.removed.root_files, 1);
        assert_eq!(stale.removed.dirs, 1, "its empty node directory");
        assert!(stale.to_string().contains("supervisor pid 1"), "{stale}");
        assert!(!ours.exists());
        assert!(foreign.exists());
        claim.namespace.release();
        assert!(foreign.exists(), "never someone else's file");
        assert!(root.exists(), "nor a directory this run did not make");
        std::fs::remove_dir_all(&root).expect("test cleanup");
    }
}
