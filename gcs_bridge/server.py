"""The gcs_bridge process: the vehicle's ground link on one side, every ground station on the other.

- vehicle: a UDP link the fc sends to (`udpin:127.0.0.1:14580`; the fc runs with
  `--gcs-link udpout:127.0.0.1:14580`);
- UDP ground endpoints (QGroundControl 14550, MAVSDK 14540): the bridge sends from a fixed local port
  to each and hears their answers on it (a UDP station answers the address a datagram came from);
- a TCP server (5760, MAVProxy and friends) taking any number of clients; they may come and go.

Messages are routed by `router.Router` and forwarded as the bytes they came as; bad bytes are
dropped and counted per link. With a capture file, every frame heard on every link is recorded,
and with a tlog every valid one, as MAVProxy logs a session (SETUP_SIGNING never: it carries a key).

Peers are pinned (common/transport.py): the vehicle link answers the first fc whose HEARTBEAT (system
1, component 1, an autopilot) it hears, and each UDP ground endpoint the station it heard, until that
one has been silent for PEER_QUIET_S; a stranger's datagram meanwhile is dropped and counted and never
redirects telemetry. At most MAX_TCP_CLIENTS ground stations are connected at once; more are refused
and counted. A message whose handling raises is a bug: counted, logged once with its traceback, and
the bridge goes on.

Signing (with a key, common/signing.py): every message from a ground link must be signed with the
key, newer than the last one of its stream (RADIO_STATUS may come unsigned); what is not is dropped
and counted per link. What goes out to ground links is signed, with one link id per ground link.
SETUP_SIGNING is never forwarded: signed with the current key it replaces the key (all zeros turn
signing off, as the spec says); otherwise it is refused. The fc's link is loopback and pinned, and
carries no signatures of its own.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from typing import Callable

from quadsitl.common import signing as sig
from quadsitl.common.capture import CaptureWriter
from quadsitl.common.tlog import TlogWriter
from quadsitl.common.fastmav import BadData, FastParser, is_bad, is_unknown
from quadsitl.common.mav import FC_COMPONENT, FC_SYSTEM, mavlink
from quadsitl.common.ratelog import Throttle
from quadsitl.common.transport import Link, parse_url
from quadsitl.gcs_bridge.router import Router

log = logging.getLogger("quadsitl.bridge")

VEHICLE = "vehicle"
PEER_QUIET_S = 5.0  # a UDP peer silent this long may be replaced by the next sender (an fc or station restart)
SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
MAX_TCP_CLIENTS = 64


def claims_vehicle(data: bytes) -> bool:
    """A datagram by which a sender becomes the bridge's vehicle: a HEARTBEAT from 1/1 with an autopilot."""
    for msg in FastParser().parse(data):
        if (not is_bad(msg) and not is_unknown(msg) and msg.get_type() == "HEARTBEAT"
                and (msg.get_srcSystem(), msg.get_srcComponent()) == (FC_SYSTEM, FC_COMPONENT)
                and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID):
            return True
    return False


class _TcpClient:
    def __init__(self, sock: socket.socket, addr, link_id: int) -> None:
        self.sock = sock
        self.name = f"tcp:{addr[0]}:{addr[1]}"
        self.parser = FastParser(stream=True)
        self.link_id = link_id


class BridgeServer:
    def __init__(self, vehicle_url: str, udp_endpoints: list[str], tcp_listen: str | None,
                 capture: CaptureWriter | None = None, signing_key: bytes | None = None, tlog: TlogWriter | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """`clock` times the peers' silences (PEER_QUIET_S); tests pass their own."""
        self.signing = sig.Signing(signing_key) if signing_key is not None else None
        self.vehicle = Link(vehicle_url, quiet_s=PEER_QUIET_S, claim=claims_vehicle, clock=clock)
        # a ground station is answered on the address it is heard from, kept until it goes quiet
        self.udp = {f"udp:{u}": Link(f"udpout:{u}", answer_sender=True, quiet_s=PEER_QUIET_S, claim=self._claims,
                                     clock=clock) for u in udp_endpoints}
        self.link_ids = {name: i + 1 for i, name in enumerate(self.udp)}  # our link id in what we sign
        self.parsers = {name: FastParser() for name in [VEHICLE, *self.udp]}
        self.throttle = Throttle(log)
        self.refused_clients = 0
        self.errors = 0
        self.tcp_listener = None
        if tcp_listen:
            url = parse_url(f"tcpin:{tcp_listen}")
            self.tcp_listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.tcp_listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.tcp_listener.bind((url.host, url.port))
            self.tcp_listener.listen(8)
        self.tcp_clients: dict[int, _TcpClient] = {}
        self.router = Router()
        self.capture = capture
        self.tlog = tlog  # every valid frame of every link, as MAVProxy logs a session (common/tlog.py)
        self._channels: dict[str, int] = {}
        self.stop_requested = False
        self._t0 = time.monotonic()

    @property
    def tcp_port(self) -> int | None:
        return self.tcp_listener.getsockname()[1] if self.tcp_listener else None

    def links(self) -> list[str]:
        return [VEHICLE, *self.udp, *(c.name for c in self.tcp_clients.values())]

    def _claims(self, data: bytes) -> bool:
        """Whether a datagram from a new sender may make it a UDP endpoint's peer: with signing, only
        if it holds a frame signed with our key (a stranger's datagram cannot take the endpoint)."""
        if self.signing is None:
            return True
        return any(self.signing.verify(bytes(m.get_msgbuf())) for m in FastParser().parse(data)
                   if hasattr(m, "get_msgbuf"))

    def _free_link_id(self) -> int:
        used = set(self.link_ids.values()) | {c.link_id for c in self.tcp_clients.values()}
        return next((i for i in range(1, 256) if i not in used), len(self.tcp_clients) % 255 + 1)

    def _send(self, name: str, data: bytes) -> None:
        if name == VEHICLE:
            self.vehicle.send(data)
            return
        if self.signing is not None:
            link_id = self.link_ids.get(name)
            if link_id is None:
                link_id = next((c.link_id for c in self.tcp_clients.values() if c.name == name), 0)
            data = self.signing.sign(data, link_id)
        if name in self.udp:
            self.udp[name].send(data)
        else:
            for c in list(self.tcp_clients.values()):
                if c.name == name:
                    try:
                        sent = c.sock.send(data)
                        if sent < len(data):
                            self.router.counters[name].dropped_no_route += 1  # a client not keeping up
                    except BlockingIOError:
                        self.router.counters[name].dropped_no_route += 1
                    except OSError:
                        self._drop_client(c)

    def _drop_client(self, c: _TcpClient) -> None:
        log.info("%s disconnected (%s)", c.name, self.router.counters[c.name].summary())
        self.tcp_clients.pop(c.sock.fileno(), None)
        self.router.forget(c.name)
        c.sock.close()

    def _record(self, name: str, data: bytes) -> None:
        if self.capture is None:
            return
        cid = self._channels.get(name)
        if cid is None:
            cid = self._channels[name] = self.capture.channel(f"ground/{name.replace(':', '_')}")
        self.capture.raw(cid, int((time.monotonic() - self._t0) * 1e6), data)

    def _tell(self, name: str, kind: str, text: str, *args) -> None:
        """A refusal on a link, logged rate-limited per link and kind (common/ratelog.py)."""
        self.throttle(f"{name}_{kind}", "%s: " + text, name, *args)

    def _refused(self, name: str, verdict: str, msg) -> None:
        c = self.router.counters[name]
        if verdict == sig.UNSIGNED:
            c.unsigned += 1
        elif verdict == sig.BAD_SIGNATURE:
            c.bad_signature += 1
        else:
            c.replayed += 1
        self._tell(name, verdict, "refused %s %s from %d/%d", verdict.replace("_", " "), msg.get_type(),
                   msg.get_srcSystem(), msg.get_srcComponent())

    def _setup_signing(self, name: str, msg, frame: bytes) -> None:
        """SETUP_SIGNING from a ground link: a new key if signed with the current one. Never forwarded."""
        self.router.counters[name].setup_signing += 1
        if self.signing is None:
            self._tell(name, "setup_signing", "SETUP_SIGNING ignored: signing is off (start with --signing-key)")
            return
        verdict = self.signing.check(frame, name)
        if verdict != sig.OK:
            self._refused(name, verdict, msg)
            return
        if msg.target_system not in (0, FC_SYSTEM):  # signing is set up for the vehicle
            self._tell(name, "setup_signing_target", "SETUP_SIGNING for system %d ignored", msg.target_system)
            return
        key = bytes(msg.secret_key)
        if not any(key) and msg.initial_timestamp == 0:
            log.warning("%s: signing turned off by a signed SETUP_SIGNING from %d/%d", name, msg.get_srcSystem(),
                        msg.get_srcComponent())
            self.signing = None
            return
        self.signing.set_key(key, msg.initial_timestamp)
        log.info("%s: signing key changed by a signed SETUP_SIGNING from %d/%d", name, msg.get_srcSystem(),
                 msg.get_srcComponent())

    def _handle(self, name: str, parser: FastParser, data: bytes) -> None:
        links = self.links()
        for msg in parser.parse(data):
            try:
                self._route(name, msg, links)
            except Exception:  # the last line: a bug, never the way input is refused
                self.errors += 1
                if self.errors == 1:
                    log.exception("%s: a %s raised (dropped; the bridge goes on)", name, msg.get_type())
                self.throttle("handler_error", "%s: a %s raised (dropped)", name, msg.get_type())

    def _route(self, name: str, msg, links: list[str]) -> None:
        """One message heard on link `name`: checked (signing), recorded and forwarded where it goes."""
        from_ground = name != VEHICLE
        if is_bad(msg) or is_unknown(msg) or not hasattr(msg, "get_msgbuf"):
            self.router.counters[name].bad_packets += 1
            if isinstance(msg, BadData):
                self._record(name, msg.data)
            return
        frame = bytes(msg.get_msgbuf())
        mid = msg.get_msgId()
        if mid == SETUP_SIGNING:  # carries a key: never recorded, never forwarded
            if from_ground:
                self._setup_signing(name, msg, frame)
            return
        self._record(name, frame)
        if from_ground and self.signing is not None:
            verdict = self.signing.check(frame, name)
            if verdict != sig.OK and not (verdict == sig.UNSIGNED and mid in sig.ALLOWED_UNSIGNED):
                self._refused(name, verdict, msg)
                return
        if self.tlog is not None:  # what was accepted (a refused frame is in the capture, not the session log)
            self.tlog.write(frame)
        target = getattr(msg, "target_system", 0) or 0
        for dest in self.router.route(name, msg.get_srcSystem(), target, links):
            self._send(dest, frame)

    def poll(self, timeout_s: float = 0.2) -> None:
        """Serve every link once (blocking up to timeout_s for something to arrive)."""
        fds: dict[int, object] = {}
        for s in self.vehicle.fileno_list():
            fds[s] = VEHICLE
        for name, link in self.udp.items():
            for s in link.fileno_list():
                fds[s] = name
        if self.tcp_listener is not None:
            fds[self.tcp_listener.fileno()] = "listener"
        for fd, c in self.tcp_clients.items():
            fds[fd] = c
        ready, _, _ = select.select(list(fds), [], [], timeout_s)
        for fd in ready:
            what = fds[fd]
            if what == "listener":
                self._accept()
            elif isinstance(what, _TcpClient):
                if what.sock.fileno() not in self.tcp_clients:
                    continue  # dropped earlier in this poll
                try:
                    data = what.sock.recv(65536)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:
                    self._drop_client(what)
                else:
                    self._handle(what.name, what.parser, data)
            else:
                link = self.vehicle if what == VEHICLE else self.udp[what]
                for data in link.recv():
                    self._handle(what, self.parsers[what], data)

    def _accept(self) -> None:
        """A new TCP ground station, unless MAX_TCP_CLIENTS are connected (then refused and counted)."""
        try:
            sock, addr = self.tcp_listener.accept()
        except OSError as exc:  # out of file descriptors, or the client gave up already
            self._tell("tcp", "accept", "could not accept a client: %s", exc)
            return
        if len(self.tcp_clients) >= MAX_TCP_CLIENTS:
            sock.close()
            self.refused_clients += 1
            self._tell("tcp", "too_many", "refused a client from %s: %d connected already", addr, MAX_TCP_CLIENTS)
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)  # a client that stops reading must not stall the others
        c = _TcpClient(sock, addr, self._free_link_id())
        self.tcp_clients[sock.fileno()] = c
        log.info("%s connected", c.name)

    def run(self) -> None:
        while not self.stop_requested:
            self.poll()

    def close(self) -> None:
        self.router.counters[VEHICLE].foreign = self.vehicle.foreign_datagrams
        for name, link in self.udp.items():
            self.router.counters[name].foreign = link.foreign_datagrams
        for name, c in self.router.counters.items():
            log.info("link %s: %s", name, c.summary())
        if self.refused_clients or self.errors:
            log.info("tcp clients refused: %d; messages that raised: %d", self.refused_clients, self.errors)
        for c in list(self.tcp_clients.values()):
            c.sock.close()
        if self.tcp_listener is not None:
            self.tcp_listener.close()
        self.vehicle.close()
        for link in self.udp.values():
            link.close()
        if self.capture is not None:
            self.capture.close()
        if self.tlog is not None:
            self.tlog.close()
