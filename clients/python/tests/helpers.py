"""Shared test material: a small floor plan, its windows, and a proxy that loses answers.

The proxy exists to test retries for real: it forwards a request to the server, lets the
server apply it, then drops the connection before the answer reaches the client, which
is exactly the failure an idempotent `seq` protects against.
"""

import socket
import threading

ROWS = ["........", "...##...", "........", "........", "........", "........"]


def window(pos, r=1, rows=ROWS):
    """What a robot at (row, col) senses: the plan's cells, '#' past the edge."""
    row, col = pos
    def cell(rr, cc):
        return rows[rr][cc] if 0 <= rr < len(rows) and 0 <= cc < len(rows[0]) else "#"
    return ["".join(cell(row + dr, col + dc) for dc in range(-r, r + 1))
            for dr in range(-r, r + 1)]


def two_robots():
    return [{"id": "r1", "start": {"row": 0, "col": 0}, "goal": {"row": 5, "col": 7}},
            {"id": "r2", "start": {"row": 5, "col": 0}, "goal": {"row": 0, "col": 7}}]


def _recv_request(conn):
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = conn.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n")[1:]:
        k, _, v = line.partition(b":")
        if k.strip().lower() == b"content-length":
            length = int(v.strip())
    while len(body) < length:
        chunk = conn.recv(65536)
        if not chunk:
            break
        body += chunk
    return head + b"\r\n\r\n" + body


class LosingProxy:
    """127.0.0.1 proxy to `upstream` (host, port): the first `lose` requests reach the
    server, but their answers are dropped (the client's connection is closed)."""

    def __init__(self, upstream, lose=1):
        self.upstream = upstream
        self.lose = lose
        self.forwarded = 0
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.running = True
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while self.running:
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            with conn:
                conn.settimeout(10)
                req = _recv_request(conn)
                with socket.create_connection(self.upstream, timeout=10) as up:
                    up.sendall(req)
                    answer = b""
                    while True:  # urllib sends Connection: close, so EOF ends it
                        chunk = up.recv(65536)
                        if not chunk:
                            break
                        answer += chunk
                self.forwarded += 1
                if self.lose > 0:
                    self.lose -= 1
                    continue  # the server applied it; the client never hears
                conn.sendall(answer)

    def close(self):
        self.running = False
        self.thread.join(5)
        self.sock.close()
