//! The real `chs serve` process on a free loopback port, with a data directory or a
//! PostgreSQL database: started, killed with SIGKILL (no shutdown, no flush) and started
//! again, for the durability and crash tests.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

pub struct Proc {
    child: Child,
    pub base: String,
    /// Everything the server printed to stdout (its logs included), collected by a thread.
    out: std::sync::Arc<std::sync::Mutex<String>>,
    drain: Option<std::thread::JoinHandle<()>>,
}

/// Where a server under test stores its sessions.
#[derive(Clone, Debug)]
pub enum StoreAt {
    /// `--data-dir` (the embedded redb store).
    Dir(PathBuf),
    /// `--store URL` (PostgreSQL).
    Postgres(String),
}

impl StoreAt {
    fn args(&self) -> Vec<std::ffi::OsString> {
        match self {
            StoreAt::Dir(d) => vec!["--data-dir".into(), d.into()],
            StoreAt::Postgres(url) => vec!["--store".into(), url.into()],
        }
    }
}

/// Starts `chs serve` on a free port with `dir` as its data directory.
pub fn start(dir: &Path, extra: &[&str]) -> Result<Proc, String> {
    start_on(&StoreAt::Dir(dir.to_path_buf()), extra)
}

/// Starts `chs serve` on a free port, storing at `at`.
pub fn start_on(at: &StoreAt, extra: &[&str]) -> Result<Proc, String> {
    start_port(at, 0, extra)
}

/// Starts `chs serve` on `port` (0: a free one), storing at `at`.
// The child is waited for in `Proc::kill9`, in `Drop`, or here when it exits at start.
#[allow(clippy::zombie_processes)]
pub fn start_port(at: &StoreAt, port: u16, extra: &[&str]) -> Result<Proc, String> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_chs"))
        .args(["serve", "--port", &port.to_string()])
        .args(at.args())
        .args(extra)
        // Quiet unless the caller asks for a level.
        .env("CHS_LOG", "warn")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        if out.read_line(&mut line).unwrap() == 0 {
            let mut err = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
            let _ = child.wait();
            return Err(err);
        }
        if let Some(url) = line.split("listening on ").nth(1) {
            let base = url.trim().to_string();
            // Keep draining stdout so the server never blocks on it.
            let collected = std::sync::Arc::new(std::sync::Mutex::new(line.clone()));
            let sink = collected.clone();
            let drain = std::thread::spawn(move || {
                for l in out.lines().map_while(Result::ok) {
                    sink.lock().unwrap().push_str(&l);
                }
            });
            return Ok(Proc {
                child,
                base,
                out: collected,
                drain: Some(drain),
            });
        }
    }
}

impl Proc {
    /// SIGKILL: no shutdown, no flush.
    pub fn kill9(self) {}

    /// Sends `signal` (`STOP`, `CONT`, ...) with kill(1).
    pub fn signal(&self, signal: &str) {
        let st = Command::new("kill")
            .arg(format!("-{signal}"))
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(st.success(), "kill -{signal} failed");
    }

    /// Kills the server and returns everything it printed (stdout and stderr).
    pub fn logs(mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if let Some(d) = self.drain.take() {
            let _ = d.join();
        }
        let mut logs = self.out.lock().unwrap().clone();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut e, &mut logs);
        }
        logs
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill(); // SIGKILL
        let _ = self.child.wait();
    }
}
