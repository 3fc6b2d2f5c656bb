"""Byte transports behind pymavlink-style link URLs: udpin:, udpout:, tcpin:, tcp:.

- `udpin:HOST:PORT` binds and answers the peer it pinned: the first sender (or the first whose
  datagram the caller's `claim` test accepts), or the `peer=` it was given.
- `udpout:HOST:PORT` sends to that address from a fixed local port and reads only its answers;
  with `answer_sender=True` (a ground station that may answer from another port) it answers the
  sender it heard, and keeps it until it has been silent for `quiet_s`.
- `tcpin:HOST:PORT` listens and serves one client at a time: a second client while the first is
  connected is closed at once and counted; after the first closes, a new one may connect.
- `tcp:HOST:PORT` connects, retrying until `connect_timeout_s`.

Pinning (peers on a loopback link are trusted, but only the one it talks to): a datagram from any
other sender is dropped and counted in `foreign_datagrams`, and never changes where `send()` goes;
refused TCP clients are counted in `refused_connections`. A link that learns a new peer after a
silence (`quiet_s`) has to measure that silence, so it reads the caller's `clock` (time.monotonic
unless given; tests pass a fake one), once per receive call; that is the only clock read here
besides `connect`'s start-up retry. Otherwise waiting belongs to the caller's scheduler
(`wait_readable`).

Sockets are non-blocking; `recv()` returns whatever is pending (datagrams or stream chunks) and
socket errors are raised, never swallowed. Port 0 binds an ephemeral port (see `local_url`).
"""

from __future__ import annotations

import errno
import logging
import select
import socket
import time
from dataclasses import dataclass
from typing import Callable

RCVBUF_BYTES = 4 * 1024 * 1024
MAX_DATAGRAMS_PER_CALL = 4096  # a stranger flooding faster than we read cannot keep one receive call spinning
log = logging.getLogger("quadsitl.link")

Address = tuple[str, int]


class LinkError(OSError):
    """A link could not be opened or used."""


@dataclass(frozen=True)
class LinkUrl:
    scheme: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.scheme}:{self.host}:{self.port}"


SCHEMES = ("udpin", "udpout", "tcpin", "tcp")


def parse_url(url: str) -> LinkUrl:
    """Split 'scheme:host:port' and check it; the message says what is wrong."""
    parts = url.split(":")
    if len(parts) != 3 or parts[0] not in SCHEMES:
        raise LinkError(f"link {url!r}: expected SCHEME:HOST:PORT with SCHEME one of {', '.join(SCHEMES)}")
    scheme, host, port_text = parts
    if host.startswith("//"):
        host = host[2:]
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(f"link {url!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise LinkError(f"link {url!r}: port {port} out of range")
    return LinkUrl(scheme, host or "127.0.0.1", port)


def _resolve(addr: Address, url: LinkUrl) -> Address:
    """An address as recvfrom() reports senders (a numeric IPv4 host), so that peers compare equal."""
    try:
        return socket.gethostbyname(addr[0]), addr[1]
    except OSError as exc:
        raise LinkError(f"link {url}: cannot resolve {addr[0]!r}: {exc.strerror or exc}") from None


class Link:
    """One MAVLink byte link; datagram (UDP) or stream (TCP), talking to one peer at a time.

    peer: udpin only, the one sender to accept and answer (`quadsitl plant --peer`).
    claim: udpin/answer_sender, a test a datagram from an unknown sender must pass before that
        sender is pinned (the plant pins the first fc that speaks, not the first datagram); also
        settable later as the `claim` attribute.
    answer_sender: udpout, answer a station that speaks from another address than the URL's.
    quiet_s: a learning link may pin a new sender once its peer has been silent this long;
        None pins the first one for good.
    """

    def __init__(
        self,
        url: str | LinkUrl,
        *,
        peer: Address | None = None,
        claim: Callable[[bytes], bool] | None = None,
        answer_sender: bool = False,
        quiet_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.url = url if isinstance(url, LinkUrl) else parse_url(url)
        self.is_stream = self.url.scheme in ("tcpin", "tcp")
        self.peer: Address | None = None
        self._listener: socket.socket | None = None
        self._sock: socket.socket | None = None
        self.bytes_sent = 0
        self.bytes_received = 0
        self.connections = 0  # stream links: how many peers have connected (a parser resets on change)
        self.foreign_datagrams = 0  # datagrams from other senders than the peer, dropped
        self.refused_connections = 0  # tcpin: clients closed because one was already connected
        self.peers_learned = 0  # udp: how many times a sender was pinned as the peer
        self.answer_sender = answer_sender
        self.quiet_s = quiet_s
        self.claim = claim  # settable: the part that owns the link may install its rule
        self._clock = clock
        self._fixed: Address | None = None  # always accepted: udpout's own address, udpin's given peer
        self._learns = False  # may pin a sender it was not told about
        self._heard_at: float | None = None  # when the peer was last heard; None: not yet
        self._told_foreign = False
        u = self.url
        if peer is not None and u.scheme != "udpin":
            raise LinkError(f"link {u}: a configured peer needs a udpin link (udpout talks to its own address)")
        if answer_sender and u.scheme != "udpout":
            raise LinkError(f"link {u}: answer_sender is for udpout links")
        try:
            if u.scheme == "udpin":
                self._sock = self._udp()
                self._sock.bind((u.host, u.port))
                if peer is not None:
                    self._fixed = self.peer = _resolve(peer, u)
                else:
                    self._learns = True
            elif u.scheme == "udpout":
                self._sock = self._udp()
                self._sock.bind(("127.0.0.1" if u.host.startswith("127.") else "", 0))
                self._fixed = self.peer = _resolve((u.host, u.port), u)
                self._learns = answer_sender
            elif u.scheme == "tcpin":
                self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._listener.bind((u.host, u.port))
                self._listener.listen(1)
                self._listener.setblocking(False)
        except OSError as exc:
            raise LinkError(f"link {u}: {exc.strerror or exc}") from None

    @staticmethod
    def _udp() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        s.setblocking(False)
        return s

    def connect(self, timeout_s: float = 10.0) -> None:
        """For tcp: connect, retrying while the server is not up yet (blocking up to timeout_s)."""
        if self.url.scheme != "tcp":
            return
        deadline = time.monotonic() + timeout_s  # the only wait in this module, used at start-up
        while True:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                s.connect((self.url.host, self.url.port))
            except OSError as exc:
                s.close()
                if time.monotonic() > deadline:
                    raise LinkError(f"link {self.url}: cannot connect: {exc.strerror or exc}") from None
                time.sleep(0.1)
                continue
            s.setblocking(False)
            self._sock = s
            self.peer = (self.url.host, self.url.port)
            self.connections += 1
            return

    @property
    def local_port(self) -> int:
        sock = self._listener or self._sock
        return sock.getsockname()[1] if sock else 0

    @property
    def local_url(self) -> str:
        """The URL with the port actually bound (useful with port 0)."""
        return f"{self.url.scheme}:{self.url.host}:{self.local_port}"

    @property
    def connected(self) -> bool:
        """A stream has a peer (datagram links are always 'connected')."""
        return not self.is_stream or self._sock is not None

    @property
    def heard(self) -> bool:
        """Someone to talk to: the peer has spoken (udp) or is connected (tcp)."""
        return self._sock is not None if self.is_stream else self._heard_at is not None

    def fileno_list(self) -> list[int]:
        return [s.fileno() for s in (self._listener, self._sock) if s is not None]

    def _admit(self, addr: Address, data: bytes, now: float) -> bool:
        """Whether a datagram from `addr` is the peer's; pins a new peer when the rules allow it."""
        if addr == self.peer or addr == self._fixed:
            self.peer = addr  # the configured address always wins back an answer_sender link
            self._heard_at = now
            return True
        heard = self._heard_at
        if self._learns and (heard is None or (self.quiet_s is not None and now - heard > self.quiet_s)):
            if self.claim is None or self.claim(data):
                if heard is not None:
                    log.info("link %s: %s was silent for %.1f s; now answering %s", self.url, self.peer,
                             now - heard, addr)
                self.peer, self._heard_at = addr, now
                self.peers_learned += 1
                return True
        self.foreign_datagrams += 1
        if not self._told_foreign:
            self._told_foreign = True
            log.warning("link %s: dropped a datagram from %s (this link talks to %s); further ones are "
                        "only counted", self.url, addr, self.peer)
        return False

    def _accept(self) -> None:
        """tcpin: take a waiting client if none is connected; refuse (close) any other."""
        while True:
            try:
                conn, addr = self._listener.accept()
            except BlockingIOError:
                return
            if self._sock is not None:
                conn.close()
                self.refused_connections += 1
                log.warning("link %s: refused a connection from %s (%s is connected; %d refused)", self.url,
                            addr, self.peer, self.refused_connections)
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock, self.peer = conn, addr
            self.connections += 1

    def recv_one(self) -> bytes | None:
        """One pending datagram (or stream chunk), or None; for lockstep loops that answer per frame.

        Cheaper than recv() when a frame is waiting: no second read just to find the queue empty.
        """
        sock = self._sock
        if self.is_stream or self._listener is not None or sock is None:
            got = self.recv()
            return b"".join(got) if got else None
        now = self._clock() if self.quiet_s is not None else 0.0
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return None
            except (ConnectionRefusedError, ConnectionResetError):
                return None
            if self._admit(addr, data, now):
                self.bytes_received += len(data)
                return data
        return None

    def recv(self) -> list[bytes]:
        """Everything pending now, without blocking: datagrams, or stream chunks."""
        if self.is_stream:
            out = self._recv_stream()
            if self._listener is not None:
                self._accept()  # after reading: a client that has just closed frees its place first
            return out
        sock = self._sock
        if sock is None:
            return []
        now = self._clock() if self.quiet_s is not None else 0.0
        out = []
        for _ in range(MAX_DATAGRAMS_PER_CALL):
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except (ConnectionRefusedError, ConnectionResetError):
                # ICMP port unreachable from an earlier send: the peer is not listening (yet)
                continue
            if self._admit(addr, data, now):
                self.bytes_received += len(data)
                out.append(data)
        return out

    def _recv_stream(self) -> list[bytes]:
        sock = self._sock
        out: list[bytes] = []
        if sock is None:
            return out
        while True:
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionResetError:
                data = b""
            if not data:  # peer closed
                sock.close()
                self._sock = None
                self.peer = None
                return out
            self.bytes_received += len(data)
            out.append(data)

    def send(self, data: bytes) -> bool:
        """Send to the peer; False when there is no peer yet (nothing to answer)."""
        sock = self._sock
        if sock is None or self.peer is None:
            return False
        try:
            if self.is_stream:
                sock.sendall(data)
            else:
                sock.sendto(data, self.peer)
        except (BlockingIOError, InterruptedError):
            # a full socket buffer: block briefly rather than lose the packet
            select.select([], [sock], [], 1.0)
            return self.send(data)
        except ConnectionRefusedError:
            return False  # UDP peer gone; the datagram is lost, as on a real link
        except (BrokenPipeError, ConnectionResetError):
            if self.is_stream:
                sock.close()
                self._sock = None
                self.peer = None
            return False
        except OSError as exc:
            if exc.errno in (errno.ENOBUFS, errno.EAGAIN):
                select.select([], [sock], [], 1.0)
                return self.send(data)
            raise
        self.bytes_sent += len(data)
        return True

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until something can be read (or a client connects), at most timeout_s."""
        fds = self.fileno_list()
        if not fds:  # a stream whose peer went away: nothing to wait on, so just pause
            select.select([], [], [], timeout_s)
            return False
        try:
            readable, _, _ = select.select(fds, [], [], timeout_s)
        except InterruptedError:
            return False
        return bool(readable)

    def close(self) -> None:
        if self.foreign_datagrams or self.refused_connections:
            log.info("link %s: refused %d datagrams from other senders and %d connections (peer %s)", self.url,
                     self.foreign_datagrams, self.refused_connections, self.peer)
        for s in (self._sock, self._listener):
            if s is not None:
                s.close()
        self._sock = self._listener = None


class MemoryLink:
    """One end of an in-process datagram link (for tests that host several parts in one process)."""

    def __init__(self) -> None:
        from collections import deque

        self.inbox: deque[bytes] = deque()
        self.other: MemoryLink | None = None
        self.peer = ("memory", 0)
        self.is_stream = False
        self.url = LinkUrl("memory", "local", 0)
        self.local_url = "memory:local:0"
        self.bytes_sent = self.bytes_received = 0
        self.foreign_datagrams = self.refused_connections = 0  # nobody else can reach an in-process link
        self.heard = True

    @classmethod
    def pair(cls) -> tuple["MemoryLink", "MemoryLink"]:
        a, b = cls(), cls()
        a.other, b.other = b, a
        return a, b

    def send(self, data: bytes) -> bool:
        self.other.inbox.append(bytes(data))
        self.bytes_sent += len(data)
        return True

    def recv(self) -> list[bytes]:
        out = list(self.inbox)
        self.inbox.clear()
        return out

    def recv_one(self) -> bytes | None:
        return self.inbox.popleft() if self.inbox else None

    def connect(self, timeout_s: float = 0.0) -> None:
        return None

    def wait_readable(self, timeout_s: float) -> bool:
        return bool(self.inbox)

    def close(self) -> None:
        self.inbox.clear()
