"""Helpers to start quadsitl parts as real processes in tests."""

from __future__ import annotations

import os
import queue
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A loopback port free right now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Up:
    """`quadsitl up` with free ports: a QGroundControl UDP port, a MAVSDK UDP port and a TCP port; `extra`
    arguments go to `up` (e.g. --set)."""

    def __init__(self, out, *extra: str) -> None:
        self.qgc, self.mavsdk = free_port(), free_port()
        self.tcp = free_port(socket.SOCK_STREAM)
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "quadsitl.tools.cli", "up", "--udp", f"127.0.0.1:{self.qgc}", "--udp", f"127.0.0.1:{self.mavsdk}",
             "--tcp", f"127.0.0.1:{self.tcp}", "--vehicle-port", str(free_port()), "--out", str(out), *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=open(out / "up.err", "w"), text=True)
        line = self.proc.stdout.readline()  # its first line, once all three parts run (or EOF if it failed)
        assert "quadsitl up: vehicle 1/1" in line, line + (out / "up.err").read_text()

    def stop(self) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGINT)
        rest = self.proc.communicate(timeout=60)[0]
        return self.proc.returncode, rest + (self.out / "up.err").read_text()


class MavProxy:
    """MAVProxy driven through its stdin, as a user types; `expect` waits for a line of its output."""

    def __init__(self, master: str, home, modules: str, cmd: str = "set param_ftp 0") -> None:
        exe = shutil.which("mavproxy.py")
        if exe is None:
            pytest.skip("MAVProxy not installed (pip install -e '.[test]')")
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1")
        env.pop("DISPLAY", None)
        self.proc = subprocess.Popen([exe, f"--master={master}", "--no-state", f"--default-modules={modules}",
                                      f"--cmd={cmd}"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, cwd=home, env=env, text=True, bufsize=1)
        self.lines: queue.Queue = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=lambda: [self.lines.put(x.rstrip("\n")) for x in self.proc.stdout], daemon=True).start()

    def expect(self, text: str, timeout_s: float = 40.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"MAVProxy never printed {text!r}:\n" + "\n".join(self.seen[-40:]))

    def say(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class Part:
    """A `quadsitl ...` subprocess whose stderr is collected and whose first stdout line is read."""

    def __init__(self, *args: str, env: dict | None = None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "quadsitl.tools.cli", *args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **(env or {})},
        )
        self.stderr_lines: list[str] = []
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()
        self.first_line = self.proc.stdout.readline()

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.stderr_lines.append(line)

    def port(self, scheme: str = "udpin") -> int:
        m = re.search(rf"{scheme}:127\.0\.0\.1:(\d+)", self.first_line)
        assert m, f"no {scheme} port in {self.first_line!r}; stderr: {''.join(self.stderr_lines)}"
        return int(m.group(1))

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        rc = self.proc.wait(timeout)
        self._t.join(5)
        return rc

    @property
    def stderr(self) -> str:
        return "".join(self.stderr_lines)
