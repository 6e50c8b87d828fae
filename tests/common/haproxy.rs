//! The real HAProxy (Debian's `haproxy` package) in front of chs nodes on loopback, with
//! the deployment's own configuration (`docker/haproxy.cfg`), for the cluster test.
//! `scripts/cluster-test.sh` installs it when missing; without it the test prints a skip.

use std::process::{Child, Command, Stdio};

/// A running HAProxy; killed when dropped.
pub struct Proxy {
    child: Child,
    pub base: String,
}

/// The `haproxy` binary: `CHS_HAPROXY`, else the first on `PATH` or in `/usr/sbin`.
pub fn binary() -> Option<String> {
    if let Ok(b) = std::env::var("CHS_HAPROXY") {
        return Some(b);
    }
    let path = std::env::var("PATH").unwrap_or_default();
    let found = path
        .split(':')
        .chain(["/usr/sbin", "/usr/local/sbin"])
        .map(|d| format!("{d}/haproxy"))
        .find(|p| std::path::Path::new(p).is_file());
    found
}

/// A free loopback port (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts `bin` with `docker/haproxy.cfg` on `port`, in front of `nodes` (three
/// `host:port`), and waits until it answers `/readyz` through a node.
pub fn start(bin: &str, port: u16, nodes: &[String; 3]) -> Proxy {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/docker/haproxy.cfg");
    let check = Command::new(bin)
        .args(["-c", "-q", "-f", cfg])
        .env("CHS_PROXY_BIND", format!("127.0.0.1:{port}"))
        .env("CHS_NODE1", &nodes[0])
        .env("CHS_NODE2", &nodes[1])
        .env("CHS_NODE3", &nodes[2])
        .output()
        .expect("haproxy runs");
    assert!(
        check.status.success(),
        "docker/haproxy.cfg is refused: {}",
        String::from_utf8_lossy(&check.stderr)
    );
    let child = Command::new(bin)
        .args(["-db", "-f", cfg])
        .env("CHS_PROXY_BIND", format!("127.0.0.1:{port}"))
        .env("CHS_NODE1", &nodes[0])
        .env("CHS_NODE2", &nodes[1])
        .env("CHS_NODE3", &nodes[2])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("haproxy starts");
    let proxy = Proxy {
        child,
        base: format!("http://127.0.0.1:{port}"),
    };
    let c = reqwest::blocking::Client::new();
    let t = std::time::Instant::now();
    while t.elapsed() < std::time::Duration::from_secs(20) {
        if c.get(format!("{}/readyz", proxy.base))
            .send()
            .is_ok_and(|r| r.status() == 200)
        {
            return proxy;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    panic!("haproxy on port {port} did not answer /readyz within 20 s");
}

impl Drop for Proxy {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
