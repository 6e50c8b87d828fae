//! The FUSE operations: a passthrough to the backing directory in which file data and new
//! names become durable (reach the backing directory) only when they are synced.
//!
//! - File data: every write and truncation is kept in memory ([`Unsynced`]); `fsync` or
//!   `fdatasync` of the file writes it into the backing file (and fsyncs that). `close`,
//!   `flush` and the end of the writing process sync nothing.
//! - New names: a file or directory created here exists in the backing directory at once
//!   (empty), but its name is durable only after an fsync of the directory that holds it
//!   (POSIX; a file's own fsync does not make its name durable). A power loss removes every
//!   name not made durable, whatever was synced into the file.
//! - Removals, renames and changes of mode or owner are durable at once (nothing here
//!   brings a removed file back or undoes a rename). chs's store does none of them.
//!
//! Every reply tells the kernel to cache nothing (zero TTLs, `FOPEN_DIRECT_IO` on every open
//! file, no writeback cache), so every read and write reaches this code.

use crate::pages::{read_full, Unsynced};
use fuser::{
    Errno, FileAttr, FileHandle, FileType, Filesystem, FopenFlags, Generation, INodeNo, LockOwner,
    OpenFlags, RenameFlags, ReplyAttr, ReplyCreate, ReplyData, ReplyDirectory, ReplyEmpty,
    ReplyEntry, ReplyOpen, ReplyWrite, Request, TimeOrNow, WriteFlags,
};
use std::collections::{BTreeSet, HashMap};
use std::ffi::OsStr;
use std::fs::{File, OpenOptions};
use std::io;
use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, SystemTime};

/// Nothing is cached by the kernel.
const TTL: Duration = Duration::ZERO;

/// What a power loss dropped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Lost {
    /// Files that had unsynced writes.
    pub files: usize,
    /// Bytes of unsynced writes (whole pages).
    pub bytes: u64,
    /// Names removed because their directory was not synced after they were created.
    pub names: usize,
}

/// The state shared by the mounted filesystem and its handle.
#[derive(Default)]
pub(crate) struct State {
    /// Inode number -> backing path.
    paths: HashMap<u64, PathBuf>,
    /// Backing path -> inode number.
    inos: HashMap<PathBuf, u64>,
    next_ino: u64,
    /// Open files: handle -> (inode, the backing file).
    handles: HashMap<u64, (u64, Arc<File>)>,
    next_fh: u64,
    /// Files with writes not synced, by inode.
    unsynced: HashMap<u64, Unsynced>,
    /// Names created and not yet made durable by an fsync of their directory.
    new_names: BTreeSet<PathBuf>,
}

impl State {
    pub(crate) fn new(backing: &Path) -> State {
        let mut s = State {
            next_ino: 2,
            next_fh: 1,
            ..State::default()
        };
        s.paths.insert(INodeNo::ROOT.0, backing.to_path_buf());
        s.inos.insert(backing.to_path_buf(), INodeNo::ROOT.0);
        s
    }

    fn ino_of(&mut self, path: &Path) -> u64 {
        if let Some(&ino) = self.inos.get(path) {
            return ino;
        }
        let ino = self.next_ino;
        self.next_ino += 1;
        self.inos.insert(path.to_path_buf(), ino);
        self.paths.insert(ino, path.to_path_buf());
        ino
    }

    fn path(&self, ino: INodeNo) -> Result<PathBuf, Errno> {
        self.paths.get(&ino.0).cloned().ok_or(Errno::ENOENT)
    }

    fn child(&self, parent: INodeNo, name: &OsStr) -> Result<PathBuf, Errno> {
        Ok(self.path(parent)?.join(name))
    }

    /// Forgets `path` and everything under it.
    fn forget_path(&mut self, path: &Path) {
        let gone: Vec<PathBuf> = self
            .inos
            .keys()
            .filter(|p| p.starts_with(path))
            .cloned()
            .collect();
        for p in gone {
            if let Some(ino) = self.inos.remove(&p) {
                self.paths.remove(&ino);
            }
        }
    }

    /// The attributes of `ino` as its readers see them (the unsynced length).
    fn attr(&mut self, ino: u64, meta: &std::fs::Metadata) -> Result<FileAttr, Errno> {
        let mut attr = FileAttr::try_from(meta).map_err(Errno::from)?;
        attr.ino = INodeNo(ino);
        if let Some(u) = self.unsynced.get(&ino) {
            attr.size = u.size();
            attr.blocks = u.size().div_ceil(512);
        }
        Ok(attr)
    }

    fn entry(&mut self, path: &Path) -> Result<FileAttr, Errno> {
        let meta = std::fs::symlink_metadata(path).map_err(Errno::from)?;
        let ino = self.ino_of(path);
        self.attr(ino, &meta)
    }

    fn open_handle(&mut self, ino: u64, file: File) -> u64 {
        let fh = self.next_fh;
        self.next_fh += 1;
        self.handles.insert(fh, (ino, Arc::new(file)));
        fh
    }

    fn file(&self, fh: FileHandle) -> Result<Arc<File>, Errno> {
        self.handles
            .get(&fh.0)
            .map(|(_, f)| f.clone())
            .ok_or(Errno::EBADF)
    }

    /// The unsynced state of `ino`, started from its backing file when there is none.
    fn unsynced_of(&mut self, ino: u64, backing: &File) -> Result<&mut Unsynced, Errno> {
        use std::collections::hash_map::Entry;
        match self.unsynced.entry(ino) {
            Entry::Occupied(e) => Ok(e.into_mut()),
            Entry::Vacant(e) => {
                let len = backing.metadata().map_err(Errno::from)?.len();
                Ok(e.insert(Unsynced::new(len)))
            }
        }
    }

    pub(crate) fn unsynced_bytes(&self) -> u64 {
        self.unsynced.values().map(Unsynced::held_bytes).sum()
    }

    /// Drops every unsynced write and every name not made durable, as a power loss does.
    pub(crate) fn power_loss(&mut self) -> Lost {
        let lost = Lost {
            files: self.unsynced.len(),
            bytes: self.unsynced_bytes(),
            names: self.new_names.len(),
        };
        self.unsynced.clear();
        // Deepest first; a name under a directory already removed is gone with it.
        let names: Vec<PathBuf> = std::mem::take(&mut self.new_names).into_iter().collect();
        for p in names.iter().rev() {
            let _ = match std::fs::symlink_metadata(p) {
                Ok(m) if m.is_dir() => std::fs::remove_dir_all(p),
                Ok(_) => std::fs::remove_file(p),
                Err(_) => Ok(()),
            };
            self.forget_path(p);
        }
        lost
    }
}

/// The filesystem the kernel talks to.
pub(crate) struct LossyFs {
    pub(crate) state: Arc<Mutex<State>>,
}

impl LossyFs {
    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic in one operation must not stop the others.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Removes the name `name` in `parent` with `rm` (a file or an empty directory): it is
    /// no longer a new name waiting for its directory's sync, and its page records go.
    fn remove(
        &self,
        parent: INodeNo,
        name: &OsStr,
        reply: ReplyEmpty,
        rm: impl FnOnce(&Path) -> io::Result<()>,
    ) {
        let mut s = self.lock();
        let r = s.child(parent, name).and_then(|p| {
            rm(&p).map_err(Errno::from)?;
            s.new_names.remove(&p);
            s.forget_path(&p);
            Ok(())
        });
        match r {
            Ok(()) => reply.ok(),
            Err(e) => reply.error(e),
        }
    }
}

/// Opens `path` for reading and, where allowed, writing.
fn open_backing(path: &Path) -> io::Result<File> {
    OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .or_else(|_| File::open(path))
}

impl Filesystem for LossyFs {
    fn lookup(&self, _req: &Request, parent: INodeNo, name: &OsStr, reply: ReplyEntry) {
        let mut s = self.lock();
        match s.child(parent, name).and_then(|p| s.entry(&p)) {
            Ok(attr) => reply.entry(&TTL, &attr, Generation(0)),
            Err(e) => reply.error(e),
        }
    }

    fn getattr(&self, _req: &Request, ino: INodeNo, fh: Option<FileHandle>, reply: ReplyAttr) {
        let mut s = self.lock();
        let meta = match (s.path(ino), fh) {
            (Ok(p), _) => std::fs::symlink_metadata(p).map_err(Errno::from),
            // Open and removed since: its open file still has attributes.
            (Err(_), Some(fh)) => s.file(fh).and_then(|f| f.metadata().map_err(Errno::from)),
            (Err(e), None) => Err(e),
        };
        match meta.and_then(|m| s.attr(ino.0, &m)) {
            Ok(attr) => reply.attr(&TTL, &attr),
            Err(e) => reply.error(e),
        }
    }

    fn setattr(
        &self,
        _req: &Request,
        ino: INodeNo,
        mode: Option<u32>,
        uid: Option<u32>,
        gid: Option<u32>,
        size: Option<u64>,
        _atime: Option<TimeOrNow>,
        _mtime: Option<TimeOrNow>,
        _ctime: Option<SystemTime>,
        fh: Option<FileHandle>,
        _crtime: Option<SystemTime>,
        _chgtime: Option<SystemTime>,
        _bkuptime: Option<SystemTime>,
        _flags: Option<fuser::BsdFileFlags>,
        _kill_suid_gid: bool,
        reply: ReplyAttr,
    ) {
        let mut s = self.lock();
        let r = (|| {
            let path = s.path(ino)?;
            if let Some(mode) = mode {
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode))
                    .map_err(Errno::from)?;
            }
            if uid.is_some() || gid.is_some() {
                std::os::unix::fs::chown(&path, uid, gid).map_err(Errno::from)?;
            }
            if let Some(size) = size {
                let file = match fh {
                    Some(fh) => s.file(fh)?,
                    None => Arc::new(open_backing(&path).map_err(Errno::from)?),
                };
                s.unsynced_of(ino.0, &file)?.truncate(size);
            }
            // Times are not kept: chs's store does not set them.
            let meta = std::fs::symlink_metadata(&path).map_err(Errno::from)?;
            s.attr(ino.0, &meta)
        })();
        match r {
            Ok(attr) => reply.attr(&TTL, &attr),
            Err(e) => reply.error(e),
        }
    }

    fn mkdir(
        &self,
        _req: &Request,
        parent: INodeNo,
        name: &OsStr,
        mode: u32,
        umask: u32,
        _owner: fuser::Owner,
        reply: ReplyEntry,
    ) {
        let mut s = self.lock();
        let r = s.child(parent, name).and_then(|p| {
            std::fs::DirBuilder::new()
                .mode(mode & !umask)
                .create(&p)
                .map_err(Errno::from)?;
            s.new_names.insert(p.clone());
            s.entry(&p)
        });
        match r {
            Ok(attr) => reply.entry(&TTL, &attr, Generation(0)),
            Err(e) => reply.error(e),
        }
    }

    fn unlink(&self, _req: &Request, parent: INodeNo, name: &OsStr, reply: ReplyEmpty) {
        // Its unsynced writes stay for handles still open; they can never be synced.
        self.remove(parent, name, reply, |p| std::fs::remove_file(p));
    }

    fn rmdir(&self, _req: &Request, parent: INodeNo, name: &OsStr, reply: ReplyEmpty) {
        self.remove(parent, name, reply, |p| std::fs::remove_dir(p));
    }

    fn rename(
        &self,
        _req: &Request,
        parent: INodeNo,
        name: &OsStr,
        newparent: INodeNo,
        newname: &OsStr,
        flags: RenameFlags,
        _owner: Option<fuser::Owner>,
        reply: ReplyEmpty,
    ) {
        if !flags.is_empty() {
            reply.error(Errno::EINVAL);
            return;
        }
        let mut s = self.lock();
        let r = (|| {
            let (from, to) = (s.child(parent, name)?, s.child(newparent, newname)?);
            std::fs::rename(&from, &to).map_err(Errno::from)?;
            s.forget_path(&to);
            s.new_names.remove(&to);
            let moved: Vec<(PathBuf, u64)> = s
                .inos
                .iter()
                .filter(|(p, _)| p.starts_with(&from))
                .map(|(p, &i)| (p.clone(), i))
                .collect();
            for (p, ino) in moved {
                let q = to.join(p.strip_prefix(&from).unwrap());
                s.inos.remove(&p);
                s.inos.insert(q.clone(), ino);
                s.paths.insert(ino, q);
            }
            // A name never made durable is still not durable where it went.
            let pending: Vec<PathBuf> = s
                .new_names
                .iter()
                .filter(|p| p.starts_with(&from))
                .cloned()
                .collect();
            for p in pending {
                s.new_names.remove(&p);
                s.new_names.insert(to.join(p.strip_prefix(&from).unwrap()));
            }
            Ok(())
        })();
        match r {
            Ok(()) => reply.ok(),
            Err(e) => reply.error(e),
        }
    }

    fn open(
        &self,
        _req: &Request,
        ino: INodeNo,
        _flags: OpenFlags,
        _kill_suid_gid: bool,
        reply: ReplyOpen,
    ) {
        let mut s = self.lock();
        let r = s
            .path(ino)
            .and_then(|p| open_backing(&p).map_err(Errno::from))
            .map(|f| s.open_handle(ino.0, f));
        match r {
            Ok(fh) => reply.opened(FileHandle(fh), FopenFlags::FOPEN_DIRECT_IO),
            Err(e) => reply.error(e),
        }
    }

    fn create(
        &self,
        _req: &Request,
        parent: INodeNo,
        name: &OsStr,
        mode: u32,
        umask: u32,
        flags: i32,
        _kill_suid_gid: bool,
        _owner: fuser::Owner,
        reply: ReplyCreate,
    ) {
        let mut s = self.lock();
        let r = (|| {
            let p = s.child(parent, name)?;
            let made = OpenOptions::new()
                .read(true)
                .write(true)
                .create_new(true)
                .mode(mode & !umask)
                .open(&p);
            let file = match made {
                Ok(f) => {
                    s.new_names.insert(p.clone());
                    f
                }
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && flags & 0o200 == 0 => {
                    // Not O_EXCL, and there already: an ordinary open.
                    open_backing(&p).map_err(Errno::from)?
                }
                Err(e) => return Err(Errno::from(e)),
            };
            let attr = s.entry(&p)?;
            let fh = s.open_handle(attr.ino.0, file);
            Ok((attr, fh))
        })();
        match r {
            Ok((attr, fh)) => reply.created(
                &TTL,
                &attr,
                Generation(0),
                FileHandle(fh),
                FopenFlags::FOPEN_DIRECT_IO,
            ),
            Err(e) => reply.error(e),
        }
    }

    fn read(
        &self,
        _req: &Request,
        ino: INodeNo,
        fh: FileHandle,
        offset: u64,
        size: u32,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        reply: ReplyData,
    ) {
        let s = self.lock();
        let r = s.file(fh).and_then(|f| match s.unsynced.get(&ino.0) {
            Some(u) => u.read(&f, offset, size).map_err(Errno::from),
            None => {
                let mut buf = vec![0; size as usize];
                let n = read_full(&f, &mut buf, offset).map_err(Errno::from)?;
                buf.truncate(n);
                Ok(buf)
            }
        });
        match r {
            Ok(data) => reply.data(&data),
            Err(e) => reply.error(e),
        }
    }

    fn write(
        &self,
        _req: &Request,
        ino: INodeNo,
        fh: FileHandle,
        offset: u64,
        data: &[u8],
        _write_flags: WriteFlags,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        reply: ReplyWrite,
    ) {
        let mut s = self.lock();
        let r = s.file(fh).and_then(|f| {
            s.unsynced_of(ino.0, &f)?
                .write(&f, offset, data)
                .map_err(Errno::from)
        });
        match r {
            Ok(()) => reply.written(data.len() as u32),
            Err(e) => reply.error(e),
        }
    }

    /// A close: nothing becomes durable.
    fn flush(
        &self,
        _req: &Request,
        _ino: INodeNo,
        _fh: FileHandle,
        _lock_owner: LockOwner,
        reply: ReplyEmpty,
    ) {
        reply.ok();
    }

    fn release(
        &self,
        _req: &Request,
        _ino: INodeNo,
        fh: FileHandle,
        _flags: OpenFlags,
        _lock_owner: Option<LockOwner>,
        _flush: bool,
        reply: ReplyEmpty,
    ) {
        self.lock().handles.remove(&fh.0);
        reply.ok();
    }

    /// `fsync` and `fdatasync` alike: the file's data and length become durable.
    fn fsync(&self, _req: &Request, ino: INodeNo, fh: FileHandle, _ds: bool, reply: ReplyEmpty) {
        let file = {
            let mut s = self.lock();
            let r = (|| {
                let Some(u) = s.unsynced.remove(&ino.0) else {
                    return s.file(fh).map(Some);
                };
                let Ok(path) = s.path(ino) else {
                    // Removed: nothing of it can become durable.
                    return Ok(None);
                };
                let w = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(Errno::from)?;
                if let Err(e) = u.sync_to(&w) {
                    s.unsynced.insert(ino.0, u);
                    return Err(Errno::from(e));
                }
                Ok(Some(Arc::new(w)))
            })();
            match r {
                Ok(f) => f,
                Err(e) => return reply.error(e),
            }
        };
        // The backing file's own fsync, outside the lock: the disk under it is real.
        match file.map(|f| f.sync_data()) {
            Some(Err(e)) => reply.error(Errno::from(e)),
            _ => reply.ok(),
        }
    }

    fn readdir(
        &self,
        _req: &Request,
        ino: INodeNo,
        _fh: FileHandle,
        offset: u64,
        mut reply: ReplyDirectory,
    ) {
        let mut s = self.lock();
        let r = (|| {
            let dir = s.path(ino)?;
            let mut entries = vec![
                (ino.0, FileType::Directory, OsStr::new(".").to_os_string()),
                (ino.0, FileType::Directory, OsStr::new("..").to_os_string()),
            ];
            let mut names: Vec<_> = std::fs::read_dir(&dir)
                .map_err(Errno::from)?
                .filter_map(Result::ok)
                .collect();
            names.sort_by_key(|e| e.file_name());
            for e in names {
                let kind = e
                    .file_type()
                    .ok()
                    .and_then(FileType::from_std)
                    .unwrap_or(FileType::RegularFile);
                let child = s.ino_of(&e.path());
                entries.push((child, kind, e.file_name()));
            }
            Ok(entries)
        })();
        match r {
            Ok(entries) => {
                for (i, (child, kind, name)) in
                    entries.into_iter().enumerate().skip(offset as usize)
                {
                    if reply.add(INodeNo(child), (i + 1) as u64, kind, name) {
                        break;
                    }
                }
                reply.ok();
            }
            Err(e) => reply.error(e),
        }
    }

    /// The names created in this directory become durable.
    fn fsyncdir(
        &self,
        _req: &Request,
        ino: INodeNo,
        _fh: FileHandle,
        _ds: bool,
        reply: ReplyEmpty,
    ) {
        let dir = {
            let mut s = self.lock();
            let Ok(dir) = s.path(ino) else {
                return reply.error(Errno::ENOENT);
            };
            s.new_names.retain(|p| p.parent() != Some(dir.as_path()));
            dir
        };
        match File::open(&dir).and_then(|d| d.sync_all()) {
            Ok(()) => reply.ok(),
            Err(e) => reply.error(Errno::from(e)),
        }
    }
}
