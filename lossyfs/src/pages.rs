//! What one file holds that is not durable yet: the pages written since its last fsync,
//! and its length, over the backing file (which holds exactly what was synced).
//!
//! Kept apart from the FUSE operations so that the arithmetic (partial pages, writes past
//! the end, truncations that are extended again) is tested on plain files.

use std::collections::BTreeMap;
use std::fs::File;
use std::io;
use std::os::unix::fs::FileExt;

/// The unit in which unsynced writes are kept.
pub const PAGE: u64 = 4096;

/// A file's unsynced state. The backing file is not changed until [`Unsynced::sync_to`].
#[derive(Debug)]
pub struct Unsynced {
    /// The length the file has for its readers and writers.
    len: u64,
    /// Bytes of the backing file from here on are no longer the file's (a truncation since
    /// the last sync): they read as zeros unless a page over them was written.
    keep: u64,
    /// Pages written since the last sync, each `PAGE` bytes, zeros past `len`.
    pages: BTreeMap<u64, Box<[u8]>>,
}

impl Unsynced {
    /// Nothing unsynced over a backing file of `backing_len` bytes.
    pub fn new(backing_len: u64) -> Unsynced {
        Unsynced {
            len: backing_len,
            keep: backing_len,
            pages: BTreeMap::new(),
        }
    }

    /// The file's length for its readers.
    pub fn size(&self) -> u64 {
        self.len
    }

    /// Bytes held in memory (whole pages), what a power loss would drop.
    pub fn held_bytes(&self) -> u64 {
        self.pages.len() as u64 * PAGE
    }

    /// The synced bytes of `[pos, pos + buf.len())` that are still the file's, zeros past.
    fn read_backing(&self, backing: &File, pos: u64, buf: &mut [u8]) -> io::Result<()> {
        let avail = self.keep.saturating_sub(pos).min(buf.len() as u64) as usize;
        read_full(backing, &mut buf[..avail], pos)?;
        buf[avail..].fill(0);
        Ok(())
    }

    /// `size` bytes from `offset`, fewer at the end of the file.
    pub fn read(&self, backing: &File, offset: u64, size: u32) -> io::Result<Vec<u8>> {
        let end = offset.saturating_add(u64::from(size)).min(self.len);
        let mut out = vec![0; end.saturating_sub(offset) as usize];
        let mut pos = offset;
        while pos < end {
            let (idx, within) = (pos / PAGE, (pos % PAGE) as usize);
            let n = ((PAGE - within as u64).min(end - pos)) as usize;
            let at = (pos - offset) as usize;
            match self.pages.get(&idx) {
                Some(page) => out[at..at + n].copy_from_slice(&page[within..within + n]),
                None => self.read_backing(backing, pos, &mut out[at..at + n])?,
            }
            pos += n as u64;
        }
        Ok(out)
    }

    /// Writes `data` at `offset`, in memory only.
    pub fn write(&mut self, backing: &File, offset: u64, data: &[u8]) -> io::Result<()> {
        let end = offset + data.len() as u64;
        let mut pos = offset;
        while pos < end {
            let (idx, within) = (pos / PAGE, (pos % PAGE) as usize);
            let n = ((PAGE - within as u64).min(end - pos)) as usize;
            if !self.pages.contains_key(&idx) {
                let mut page = vec![0; PAGE as usize].into_boxed_slice();
                // What the page holds now: the synced bytes up to the current length.
                let upto = self.len.saturating_sub(idx * PAGE).min(PAGE) as usize;
                self.read_backing(backing, idx * PAGE, &mut page[..upto])?;
                self.pages.insert(idx, page);
            }
            let at = (pos - offset) as usize;
            self.pages.get_mut(&idx).unwrap()[within..within + n]
                .copy_from_slice(&data[at..at + n]);
            pos += n as u64;
        }
        self.len = self.len.max(end);
        Ok(())
    }

    /// Sets the length to `len` (shorter or longer; what is added reads as zeros).
    pub fn truncate(&mut self, len: u64) {
        if len < self.len {
            self.keep = self.keep.min(len);
            let first_gone = len.div_ceil(PAGE);
            self.pages.split_off(&first_gone);
            if len % PAGE != 0 {
                if let Some(page) = self.pages.get_mut(&(len / PAGE)) {
                    page[(len % PAGE) as usize..].fill(0);
                }
            }
        }
        self.len = len;
    }

    /// Makes the backing file what the writers see (it still needs its own fsync to be on
    /// the disk under it).
    pub fn sync_to(&self, backing: &File) -> io::Result<()> {
        if backing.metadata()?.len() > self.keep {
            backing.set_len(self.keep)?;
        }
        for (idx, page) in &self.pages {
            let start = idx * PAGE;
            let n = self.len.saturating_sub(start).min(PAGE) as usize;
            backing.write_all_at(&page[..n], start)?;
        }
        backing.set_len(self.len)
    }
}

/// Reads `buf.len()` bytes at `pos`, zeros past the end of the file.
pub fn read_full(file: &File, buf: &mut [u8], pos: u64) -> io::Result<usize> {
    let mut done = 0;
    while done < buf.len() {
        match file.read_at(&mut buf[done..], pos + done as u64) {
            Ok(0) => break,
            Ok(n) => done += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    buf[done..].fill(0);
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A backing file with `bytes` in it, opened read-write (and removed: nothing is left).
    fn backing(name: &str, bytes: &[u8]) -> File {
        let dir = std::env::temp_dir().join(format!("lossyfs-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, bytes).unwrap();
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        f
    }

    fn contents(f: &File) -> Vec<u8> {
        let mut out = vec![0; f.metadata().unwrap().len() as usize];
        read_full(f, &mut out, 0).unwrap();
        out
    }

    #[test]
    fn writes_are_read_back_before_the_sync_and_reach_the_backing_only_with_it() {
        let old: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
        let f = backing("rw", &old);
        let mut u = Unsynced::new(old.len() as u64);
        u.write(&f, 4000, &[7; 200]).unwrap(); // across a page boundary
        u.write(&f, 12_000, b"tail").unwrap(); // past the end: a hole of zeros
        let mut want = old.clone();
        want[4000..4200].fill(7);
        want.resize(12_000, 0);
        want.extend_from_slice(b"tail");
        assert_eq!(u.read(&f, 0, 20_000).unwrap(), want);
        assert_eq!(u.read(&f, 4100, 10).unwrap(), want[4100..4110]);
        assert_eq!(
            contents(&f),
            old,
            "nothing reaches the backing before the sync"
        );
        u.sync_to(&f).unwrap();
        assert_eq!(contents(&f), want);
    }

    #[test]
    fn a_truncation_then_an_extension_reads_zeros_not_the_old_bytes() {
        let old = vec![9u8; 3 * PAGE as usize];
        let f = backing("trunc", &old);
        let mut u = Unsynced::new(old.len() as u64);
        u.write(&f, 10, b"abc").unwrap();
        u.truncate(5);
        u.truncate(2 * PAGE + 100);
        u.write(&f, PAGE + 1, b"x").unwrap();
        let mut want = vec![9u8; 5];
        want.resize(2 * PAGE as usize + 100, 0);
        want[PAGE as usize + 1] = b'x';
        assert_eq!(u.read(&f, 0, 1 << 20).unwrap(), want);
        u.sync_to(&f).unwrap();
        assert_eq!(contents(&f), want);
    }
}
