"""A small client of the station service (standard library only): start ``twinspect serve`` as a process, post
frames, read answers. Used by ``twinspect bench serve`` and the tests; a station's PLC bridge can start from it.
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from twinspect.serve.errors import ServeError

__all__ = ["multipart", "ServiceProcess", "Client"]


def multipart(fields: Mapping[str, str], files: Mapping[str, tuple[str, bytes]]) -> tuple[bytes, str]:
    """A ``multipart/form-data`` body and its content type from text ``fields`` and ``files`` (name: data)."""
    boundary = uuid.uuid4().hex
    parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode()
             for k, v in fields.items()]
    for k, (filename, data) in files.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"; filename="{filename}"\r\n'
                     f"Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


class Client:
    """One keep-alive HTTP connection to the service (not thread-safe: one per thread)."""

    def __init__(self, host: str, port: int, timeout_s: float = 300.0) -> None:
        self.conn = http.client.HTTPConnection(host, port, timeout=timeout_s)

    def request(self, method: str, path: str, body: bytes | None = None, content_type: str | None = None
                ) -> tuple[int, dict[str, str], bytes]:
        headers = {"Content-Type": content_type} if content_type else {}
        self.conn.request(method, path, body, headers)
        r = self.conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()

    def get_json(self, path: str) -> tuple[int, Any]:
        status, _, data = self.request("GET", path)
        return status, json.loads(data)

    def post_frame(self, rgb: bytes, depth: bytes, **fields: str) -> tuple[int, dict[str, str], Any]:
        """``POST /inspect``: status, headers and the JSON answer."""
        body, ctype = multipart({k: v for k, v in fields.items() if v is not None},
                                {"rgb": ("rgb.png", rgb), "depth": ("depth.png", depth)})
        status, headers, data = self.request("POST", "/inspect", body, ctype)
        return status, headers, json.loads(data)

    def close(self) -> None:
        self.conn.close()


class ServiceProcess:
    """``twinspect serve`` in a child process (``python -m twinspect serve ... --port 0``), ready when started.

    Parameters
    ----------
    args : sequence of str
        The options after ``serve`` (``--model``, ``--camera``, ``--out``, ...; not ``--port``).
    host : str
    timeout_s : float
        How long the service may take to start (workers build their Inspectors).
    """

    def __init__(self, args: Sequence[str], host: str = "127.0.0.1", timeout_s: float = 180.0,
                 log: Path | None = None) -> None:
        self.args, self.host, self.timeout_s, self.log = list(args), host, timeout_s, log
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0
        self.lines: list[str] = []

    def start(self) -> ServiceProcess:
        cmd = [sys.executable, "-m", "twinspect", "serve", *self.args, "--host", self.host, "--port", "0"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ))
        ready = threading.Event()
        threading.Thread(target=self._pump, args=(ready,), daemon=True).start()
        if not ready.wait(self.timeout_s) or not self.port:
            self.kill()
            raise ServeError(f"the service did not start within {self.timeout_s:.0f} s: {' | '.join(self.lines[-5:])}",
                             500)
        return self

    def _pump(self, ready: threading.Event) -> None:
        assert self.proc is not None and self.proc.stderr is not None  # start() made them
        sink = open(self.log, "a", encoding="utf-8") if self.log else None  # noqa: SIM115 (closed below)
        try:
            for raw in self.proc.stderr:
                line = raw.decode("utf-8", "replace").rstrip()
                self.lines.append(line)
                if sink:
                    sink.write(line + "\n")
                    sink.flush()
                if "listening on http://" in line:
                    self.port = int(line.split("listening on http://", 1)[1].split()[0].rsplit(":", 1)[1])
                    ready.set()
        finally:
            if sink:
                sink.close()
            ready.set()

    @property
    def pid(self) -> int:
        assert self.proc is not None  # started
        return self.proc.pid

    def client(self) -> Client:
        return Client(self.host, self.port)

    def wait_idle(self, timeout_s: float = 60.0) -> None:
        """Wait until no frame is in work and every image is written."""
        c = self.client()
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                _, h = c.get_json("/health")
                if h["queue"]["in_work"] == 0 and h["workers"]["writing_images"] == 0:
                    return
                time.sleep(0.05)
        finally:
            c.close()

    def kill(self) -> None:
        """SIGKILL (a crash): nothing of the service runs its shutdown."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(30)

    def stop(self, timeout_s: float = 30.0) -> int | None:
        """SIGTERM and wait (uvicorn shuts down, the workers stop)."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.proc.returncode

    def __enter__(self) -> ServiceProcess:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()
