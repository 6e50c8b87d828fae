//! The filesystem itself, mounted for real: what is synced survives a power loss, what is
//! not does not. They mount FUSE, so they run where `CHS_TEST_FUSE=1` says it works
//! (`bash scripts/powerloss-test.sh` sets it); without it they say so and pass.

use super::*;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::FileExt;

fn fuse_wanted() -> bool {
    let on = std::env::var("CHS_TEST_FUSE").as_deref() == Ok("1");
    if !on {
        eprintln!("SKIP: set CHS_TEST_FUSE=1 to mount FUSE (bash scripts/powerloss-test.sh)");
    }
    on
}

/// A backing directory and a mount point, fresh.
struct Dirs {
    root: PathBuf,
    backing: PathBuf,
    mnt: PathBuf,
}

impl Dirs {
    fn new(name: &str) -> Dirs {
        let root = std::env::temp_dir().join(format!("lossyfs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let (backing, mnt) = (root.join("backing"), root.join("mnt"));
        std::fs::create_dir_all(&backing).unwrap();
        std::fs::create_dir_all(&mnt).unwrap();
        Dirs { root, backing, mnt }
    }

    fn mount(&self) -> Mounted {
        Mounted::mount(&self.backing, &self.mnt).unwrap_or_else(|e| panic!("{e}"))
    }
}

impl Drop for Dirs {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

fn sync_dir(p: &Path) {
    File::open(p).unwrap().sync_all().unwrap();
}

#[test]
fn a_write_without_fsync_is_lost_and_one_with_fsync_is_kept() {
    if !fuse_wanted() {
        return;
    }
    let d = Dirs::new("write");
    let fs = d.mount();
    let (kept, lost) = (d.mnt.join("kept"), d.mnt.join("lost"));
    for p in [&kept, &lost] {
        File::create(p).unwrap();
    }
    sync_dir(&d.mnt);
    let mut f = OpenOptions::new().write(true).open(&kept).unwrap();
    f.write_all(b"synced").unwrap();
    f.sync_all().unwrap();
    f.write_all(b" and then not").unwrap();
    let mut g = OpenOptions::new().write(true).open(&lost).unwrap();
    g.write_all(&[5; 10_000]).unwrap();
    drop((f, g));
    // Readers see every write; the disk under it holds only the synced ones.
    assert_eq!(std::fs::read(&kept).unwrap(), b"synced and then not");
    assert_eq!(std::fs::read(&lost).unwrap(), vec![5; 10_000]);
    assert_eq!(std::fs::read(d.backing.join("kept")).unwrap(), b"synced");
    assert_eq!(std::fs::read(d.backing.join("lost")).unwrap(), b"");
    assert!(fs.unsynced_bytes() >= 10_000);

    let lost_now = fs.power_loss();
    assert_eq!((lost_now.files, lost_now.names), (2, 0), "{lost_now:?}");
    // Gone at once, and after a new mount.
    assert_eq!(std::fs::read(&kept).unwrap(), b"synced");
    fs.unmount().unwrap();
    let fs = d.mount();
    assert_eq!(std::fs::read(&kept).unwrap(), b"synced");
    assert_eq!(std::fs::read(&lost).unwrap(), b"");
    fs.unmount().unwrap();
}

#[test]
fn an_overwrite_or_a_truncation_without_fsync_leaves_the_synced_bytes() {
    if !fuse_wanted() {
        return;
    }
    let d = Dirs::new("overwrite");
    std::fs::write(d.backing.join("f"), vec![1u8; 20_000]).unwrap();
    let fs = d.mount();
    let p = d.mnt.join("f");
    let f = OpenOptions::new().read(true).write(true).open(&p).unwrap();
    f.write_all_at(&[2; 100], 5_000).unwrap();
    f.set_len(7_000).unwrap();
    let mut got = vec![0; 8_000];
    assert_eq!(f.read_at(&mut got, 0).unwrap(), 7_000);
    assert_eq!(got[5_000..5_100], [2; 100]);
    assert_eq!(std::fs::metadata(&p).unwrap().len(), 7_000);
    drop(f);
    fs.power_loss();
    assert_eq!(std::fs::read(&p).unwrap(), vec![1u8; 20_000]);
    fs.unmount().unwrap();
}

#[test]
fn a_new_file_survives_only_once_its_directory_is_synced() {
    if !fuse_wanted() {
        return;
    }
    let d = Dirs::new("names");
    let fs = d.mount();
    std::fs::create_dir(d.mnt.join("sub")).unwrap();
    sync_dir(&d.mnt);
    // Both files synced; only the directory of the second one.
    for name in ["sub/unnamed", "named"] {
        let mut f = File::create(d.mnt.join(name)).unwrap();
        f.write_all(name.as_bytes()).unwrap();
        f.sync_all().unwrap();
    }
    sync_dir(&d.mnt);
    let lost = fs.power_loss();
    assert_eq!(lost.names, 1, "{lost:?}");
    fs.unmount().unwrap();
    let fs = d.mount();
    assert!(!d.mnt.join("sub/unnamed").exists());
    assert!(d.mnt.join("sub").is_dir());
    assert_eq!(std::fs::read(d.mnt.join("named")).unwrap(), b"named");
    fs.unmount().unwrap();
}
