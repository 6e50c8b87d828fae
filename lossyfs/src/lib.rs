//! Test support: a FUSE filesystem that loses, on command, everything that was not synced,
//! as a power loss does. It exists so that chs's tests can show that an acknowledged step
//! survives a power loss (not only a `kill -9`, after which the kernel still writes out
//! what the process left in its page cache). LazyFS, the filesystem Jepsen uses for this,
//! is built from its GitHub sources, which this project may neither commit nor fetch in CI
//! (CI reaches crates.io, PyPI and Debian's packages only); this is the closest thing built
//! from those: a passthrough over a backing directory on the `fuser` crate.
//!
//! What it keeps (see `fs.rs`): every write and truncation in memory until the file is
//! fsynced (`fsync` or `fdatasync`); every new name until its directory is fsynced. The
//! backing directory holds exactly what was synced, so [`Mounted::power_loss`] (drop what
//! is held, remove the names not made durable) leaves what a disk would hold after the
//! power went: that, and only that, is there after an unmount and a new mount.
//!
//! Mounting needs `/dev/fuse` and either root (a plain `mount(2)`) or Debian's `fuse3`
//! package (`fusermount3`); [`Mounted::mount`] mounts with `auto_unmount`, which always
//! needs `fusermount3`, so that a test that dies leaves no mount behind.

mod fs;
pub mod pages;

pub use fs::Lost;

use fuser::{BackgroundSession, Config, MountOption};
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A mounted lossy filesystem. Unmounting it (or dropping it) is a power loss too: the
/// backing directory then holds exactly what was synced.
pub struct Mounted {
    session: Option<BackgroundSession>,
    state: Arc<Mutex<fs::State>>,
    mountpoint: PathBuf,
}

impl Mounted {
    /// Mounts a lossy view of `backing` (a directory) at `mountpoint` (an empty directory).
    pub fn mount(backing: &Path, mountpoint: &Path) -> io::Result<Mounted> {
        let backing = backing.canonicalize()?;
        let state = Arc::new(Mutex::new(fs::State::new(&backing)));
        let fs = fs::LossyFs {
            state: state.clone(),
        };
        let mut config = Config::default();
        config.mount_options = vec![
            MountOption::FSName("lossyfs".into()),
            MountOption::AutoUnmount,
        ];
        config.n_threads = Some(2);
        let session = fuser::spawn_mount(fs, mountpoint, &config).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!(
                    "cannot mount a FUSE filesystem at {}: {e} (it needs /dev/fuse, the right \
                     to mount, and fusermount3 from Debian's fuse3 package)",
                    mountpoint.display()
                ),
            )
        })?;
        Ok(Mounted {
            session: Some(session),
            state,
            mountpoint: mountpoint.to_path_buf(),
        })
    }

    pub fn mountpoint(&self) -> &Path {
        &self.mountpoint
    }

    /// The power goes: every write not synced and every name whose directory was not
    /// synced since it was created are dropped, now, while mounted. Returns what was lost.
    pub fn power_loss(&self) -> Lost {
        self.state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .power_loss()
    }

    /// Bytes of unsynced writes held now.
    pub fn unsynced_bytes(&self) -> u64 {
        self.state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .unsynced_bytes()
    }

    /// Unmounts, after a power loss: nothing that was not synced is kept.
    pub fn unmount(mut self) -> io::Result<()> {
        self.power_loss();
        match self.session.take() {
            Some(s) => s.umount_and_join(),
            None => Ok(()),
        }
    }
}

impl Drop for Mounted {
    fn drop(&mut self) {
        if let Some(s) = self.session.take() {
            self.power_loss();
            let _ = s.umount_and_join();
        }
    }
}

#[cfg(test)]
mod tests;
