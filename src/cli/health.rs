//! `chs healthcheck`: the container's healthcheck, a dependency-free HTTP probe of the
//! local server's `/healthz` (the slim runtime image has no curl).

use clap::Args;

#[derive(Args)]
pub struct HealthArgs {
    #[arg(long, env = "CHS_PORT", default_value_t = 8080)]
    port: u16,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 2)]
    timeout: u64,
}

/// Probes `127.0.0.1:<port>/healthz`: Ok when it answers 200.
pub fn run(a: HealthArgs) -> Result<(), String> {
    use std::io::{Read, Write};
    let t = std::time::Duration::from_secs(a.timeout.max(1));
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], a.port));
    let mut s = std::net::TcpStream::connect_timeout(&addr, t)
        .map_err(|e| format!("cannot connect to {addr}: {e}"))?;
    s.set_read_timeout(Some(t)).map_err(|e| e.to_string())?;
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
        .map_err(|e| format!("cannot send: {e}"))?;
    let mut head = [0u8; 12];
    s.read_exact(&mut head)
        .map_err(|e| format!("no answer: {e}"))?;
    if &head[9..12] == b"200" {
        Ok(())
    } else {
        Err(format!("unhealthy: {}", String::from_utf8_lossy(&head)))
    }
}
