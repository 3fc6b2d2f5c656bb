"""The plant process: the simulator behind a PX4-simulator MAVLink link, and the owner of time.

Lockstep (default): send frame k (its HIL_SENSOR stamped t_k, the other samples due, then
HIL_STATE_QUATERNION with time_usec = t_k, a marker for fcs that wait for one), wait for the
HIL_ACTUATOR_CONTROLS whose time_usec is t_k (PX4's rule: the answer carries the HIL_SENSOR's time),
then integrate to t_k+1. No controls, no time. Waiting polls the socket briefly and then blocks in select, so a silent
fc costs no CPU; a line is logged every few seconds while it stays silent.

Realtime: frames are paced to the monotonic clock (times a speed factor); the latest controls are
held; with no controls for `controls_timeout_s` the motors spin down.

One fc at a time (both clocks): on udpin the plant pins the first sender of a HIL_ACTUATOR_CONTROLS
or HEARTBEAT from the fc's system (`claims_fc`), or the `--peer` it was given; datagrams from anyone
else are dropped and counted by the link (`foreign_datagrams`) and never change where frames go. An fc
silent for FC_QUIET_S may be replaced by the next one that claims the link (a restarted fc speaks from
a new port); in lockstep the plant then shows it the waiting frame again.
On tcpin a second connection while the fc is connected is refused; after it closes, a new one may come.

This module is the only place in plant/ that reads the wall clock.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from quadsitl.common.runtime import SpinBudget
from quadsitl.common.capture import CaptureWriter
from quadsitl.common.fastmav import FastPacker, FastParser, fast_type, is_bad, is_unknown
from quadsitl.common.mav import FC_SYSTEM, PLANT_COMPONENT, PLANT_SYSTEM, mavlink
from quadsitl.common.transport import Link
from quadsitl.plant.impairments import LinkImpairments
from quadsitl.plant.sim import Simulator, clamp_controls
from quadsitl.plant.wire import DEBUG_FORCE, DEBUG_GAMMA, DEBUG_TORQUE, DEBUG_WIND, WireEncoder

log = logging.getLogger("quadsitl.plant")
_CONTROLS = fast_type("HIL_ACTUATOR_CONTROLS")  # what the plant's FastParser makes of the fc's controls

TRUTH_FIELDS = (
    "p_n", "p_e", "p_d", "v_n", "v_e", "v_d", "q_w", "q_x", "q_y", "q_z", "w_x", "w_y", "w_z",
    "rotor0", "rotor1", "rotor2", "rotor3", "gamma_x", "gamma_y",
    "f_n", "f_e", "f_d", "m_x", "m_y", "m_z", "wind_n", "wind_e", "wind_d", "armed", "gamma_max",
)

BLOCK_S = 0.2  # longest single block, so signals are noticed
WARN_EVERY_S = 3.0
FC_QUIET_S = 3.0
_CLAIM_IDS = frozenset({mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, mavlink.MAVLINK_MSG_ID_HEARTBEAT})


def claims_fc(data: bytes) -> bool:
    """A datagram by which a sender becomes the plant's fc: a valid HIL_ACTUATOR_CONTROLS or HEARTBEAT
    from the fc's system id. Only asked before a peer is pinned, so a full decode is affordable."""
    for msg in FastParser().parse(data):
        if (hasattr(msg, "get_srcSystem") and not is_bad(msg) and msg.get_msgId() in _CLAIM_IDS
                and msg.get_srcSystem() == FC_SYSTEM):
            return True
    return False


@dataclass
class PlantCounters:
    frames: int = 0
    tx_packets: int = 0
    rx_datagrams: int = 0
    rx_messages: int = 0
    bad_packets: int = 0
    unknown_messages: int = 0
    ignored_messages: int = 0
    controls: int = 0
    clamped_controls: int = 0
    stale_controls: int = 0
    future_controls: int = 0
    fc_heartbeats: int = 0
    timeouts: int = 0
    foreign_datagrams: int = 0  # from other senders than the fc (the link's count, copied at close)
    refused_connections: int = 0  # tcpin: a second fc while one was connected
    extra: dict = field(default_factory=dict)

    def summary(self) -> str:
        keys = ("frames", "rx_messages", "controls", "bad_packets", "unknown_messages", "ignored_messages",
                "clamped_controls", "stale_controls", "future_controls", "foreign_datagrams", "refused_connections")
        return ", ".join(f"{k}={getattr(self, k)}" for k in keys)


class PlantServer:
    """Runs a Simulator against one fc link, in lockstep or realtime."""

    def __init__(
        self,
        sim: Simulator,
        link: Link,
        *,
        lockstep: bool = True,
        speed: float = 1.0,
        capture: CaptureWriter | None = None,
    ) -> None:
        self.sim = sim
        self.link = link
        self._spin = SpinBudget()  # lockstep: poll briefly, then block (none while confined to one core)
        self.lockstep = lockstep
        self.speed = speed
        self.capture = capture
        if capture is not None:
            self._ch_tx = capture.channel("sim/plant_to_fc")
            self._ch_rx = capture.channel("sim/fc_to_plant")
            self._ch_truth = capture.channel("plant/truth", "floats", TRUTH_FIELDS)
        self.parser = FastParser(["HIL_ACTUATOR_CONTROLS"], stream=link.is_stream)
        link.claim = claims_fc  # the first fc that speaks becomes the peer (unless one was configured)
        if getattr(link, "quiet_s", 0.0) is None:
            link.quiet_s = FC_QUIET_S  # ... and a silent one may be replaced (a configured peer never is)
        self._peers_learned = 0
        self._connections = 0
        self._new_peer = False
        self.encoder = WireEncoder(FastPacker(PLANT_SYSTEM, PLANT_COMPONENT), sim.cfg.home)
        self.impair = LinkImpairments(sim.cfg.link_impairments, np.random.default_rng(sim.link_seed))
        self.counters = PlantCounters()
        self.stop_requested = False
        self._pending_controls: tuple[list[float], bool] | None = None
        self._latest_controls: tuple[list[float], bool] | None = None
        self._heartbeat_every = max(1, int(round(sim.cfg.frame_rate_hz)))
        kinds = {type(d).__name__ for d in sim.cfg.disturbances}
        types = {getattr(d, "type", "") for d in sim.cfg.disturbances}
        self._send_gamma = "PaperRandomConfig" in kinds
        self._send_force = bool(types & {"force_step", "force_sine"})
        self._send_torque = bool(types & {"torque_step", "torque_sine"})
        self._send_wind = "wind" in types
        self._reported = None
        self._frame_sensor = b""

    # ------------------------------------------------------------------ incoming

    def _handle_incoming(self, one: bool = False) -> None:
        """Serve what the fc sent: everything pending, or (one=True) a single datagram."""
        if one:
            data = self.link.recv_one()
            got = [data] if data is not None else []
        else:
            got = self.link.recv()
        if self.link.is_stream and self.link.connections != self._connections:
            self._connections = self.link.connections
            self.parser.reset()  # a new client: nothing of the old one's bytes carries over
            log.info("fc connected from %s", self.link.peer)
            self._new_peer = True
        learned = getattr(self.link, "peers_learned", 0)
        if learned != self._peers_learned:
            if self._peers_learned:
                log.info("a new fc took the link: %s", self.link.peer)
                self._new_peer = True
            self._peers_learned = learned
        for data in got:
            self.counters.rx_datagrams += 1
            if self.capture is not None:
                self.capture.raw(self._ch_rx, self.sim.time_us, data)
            for msg in self.parser.parse(data):
                self._handle(msg)

    def _handle(self, msg) -> None:
        c = self.counters
        controls_msg = type(msg) is _CONTROLS  # the parser's own tuple: neither bad nor unknown
        if not controls_msg:
            if is_bad(msg):
                c.bad_packets += 1
                return
            if is_unknown(msg):
                c.unknown_messages += 1
                return
        c.rx_messages += 1
        mtype = "HIL_ACTUATOR_CONTROLS" if controls_msg else msg.get_type()
        if mtype == "HIL_ACTUATOR_CONTROLS":
            if self.lockstep and msg.time_usec != self.sim.time_us:  # not this frame's answer: thrown away
                if msg.time_usec < self.sim.time_us:
                    c.stale_controls += 1
                else:
                    c.future_controls += 1
                return
            controls, bad = clamp_controls(list(msg.controls), self.sim.rotors.n)
            if bad:
                c.clamped_controls += 1
                if c.clamped_controls <= 5 or c.clamped_controls % 1000 == 0:
                    log.warning("controls out of [0, 1] or not finite were clamped (%d so far): %r",
                                c.clamped_controls, list(msg.controls[: self.sim.rotors.n]))
            armed = bool(msg.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            c.controls += 1
            if self.lockstep:
                self._pending_controls = (controls, armed)
            else:
                self._latest_controls = (controls, armed)
                self._last_controls_wall = time.monotonic()
        elif mtype == "HEARTBEAT":
            c.fc_heartbeats += 1
        elif mtype == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_INJECT_FAILURE:
            refused = self.sim.failures.request_mavlink(msg.param1, msg.param2, msg.param3)  # applied next frame
            if refused:
                c.ignored_messages += 1
                log.warning("INJECT_FAILURE from the fc refused: %s", refused)
        else:
            c.ignored_messages += 1

    # ------------------------------------------------------------------ outgoing

    def _send_frame(self) -> None:
        sim, enc = self.sim, self.encoder
        t = sim.time_us
        tagged = enc.frame_messages(sim.deliveries(), t)
        self._frame_sensor = frame = tagged[0][1]  # the frame's HIL_SENSOR: its time_usec is what the fc answers
        self._new_peer = False  # whoever is connected now sees this frame
        delayed, packets = [], []  # older HIL_SENSORs (readings: after the frame), and the other messages
        for k in range(1, len(tagged)):
            kind, p = tagged[k]
            (delayed if kind == "HIL_SENSOR" else packets).append(p)
        d = sim.last_disturbance
        refresh = self.counters.frames % self._heartbeat_every == 0
        if d is not self._reported or refresh:  # held values: sent when they change, and once a second
            self._reported = d
            if self._send_gamma:
                packets.append(enc.debug_vect(DEBUG_GAMMA, t, (d.gamma_m_s4[0], d.gamma_m_s4[1], 0.0)))
            if self._send_force:
                packets.append(enc.debug_vect(DEBUG_FORCE, t, d.force_ned_n))
            if self._send_torque:
                packets.append(enc.debug_vect(DEBUG_TORQUE, t, d.torque_frd_nm))
            if self._send_wind:
                packets.append(enc.debug_vect(DEBUG_WIND, t, d.wind_ned_m_s))
        if refresh:
            packets.append(enc.heartbeat())
        # the frame's HIL_SENSOR after everything of this frame (a PX4-style fc answers it as it reads it:
        # what came before is in that tick), before the delayed samples (which would otherwise read as frames)
        packets.append(enc.ground_truth(t, sim.state, sim.specific_force_frd()))
        marker = len(packets) - 1
        packets.append(frame)
        packets.extend(delayed)
        if self.impair.active:  # sensor data may be lost, the frame may not: its clock goes again, protected,
            packets.append(enc.frame_clock(t))  # as a HIL_SENSOR with no bits (the same frame, to the fc)
            packets = self.impair.apply(packets, frozenset((marker, len(packets) - 1)))
        data = b"".join(packets)  # one datagram per frame: one syscall, parsed message by message
        if self.link.send(data):
            self.counters.tx_packets += len(packets)
            if self.capture is not None:
                self.capture.raw(self._ch_tx, t, data)
        if self.capture is not None:
            self._record_truth(t, d)
        self.counters.frames += 1
        if sim._later:  # the fc works on the frame meanwhile (lockstep waits on it)
            sim.sample_later()

    def _record_truth(self, t: int, d) -> None:
        sim = self.sim
        rotors = (list(sim.rotors.speed_rad_s) + [0.0] * 4)[:4]
        self.capture.floats(
            self._ch_truth, t,
            (*sim.state, *rotors, *d.gamma_m_s4, *d.force_ned_n, *d.torque_frd_nm, *d.wind_ned_m_s,
             1.0 if sim.armed else 0.0, sim.max_abs_gamma),
        )

    # ------------------------------------------------------------------ clocks

    def wait_for_peer(self) -> bool:
        """Block until an fc has spoken (udpin, also a configured --peer) or connected (tcpin); False if stopped."""
        waited = 0.0
        next_warn = WARN_EVERY_S
        while not self.link.heard and not self.stop_requested:
            if self.link.wait_readable(BLOCK_S):
                self._handle_incoming()
            else:
                waited += BLOCK_S
                if waited >= next_warn:
                    log.info("waiting for an fc to connect on %s (%.0f s so far)", self.link.local_url, waited)
                    next_warn += WARN_EVERY_S * 3
        return self.link.heard

    def _wait_controls(self) -> bool:
        """Lockstep: serve the link until the controls answering this frame arrive."""
        link = self.link
        start = time.monotonic()
        spin_until = start + self._spin.seconds(start)
        next_warn = start + WARN_EVERY_S
        while self._pending_controls is None:
            if self.stop_requested:
                return False
            self._handle_incoming(one=True)
            if self._pending_controls is not None:
                break
            if self._new_peer:  # a reconnected fc has not seen this frame: show it again
                self._new_peer = False
                self._resend_frame()
            now = time.monotonic()
            if now < spin_until:
                continue
            if not link.wait_readable(BLOCK_S):
                if link.is_stream and self.parser.pending:  # a partial frame that never completes: junk
                    for msg in self.parser.resync():
                        self._handle(msg)
                    continue
                now = time.monotonic()
                if now >= next_warn:
                    self.counters.timeouts += 1
                    log.warning(
                        "lockstep: no controls answering t=%.3f s for %.0f s; waiting for the fc (peer %s)",
                        self.sim.time_s, now - start, link.peer,
                    )
                    next_warn = now + WARN_EVERY_S
                    # the frame may have been lost before the fc saw it: send the marker again
                    self._resend_frame()
        return True

    def _resend_frame(self) -> None:
        """Show the waiting frame again: the HIL_STATE_QUATERNION marker and its HIL_SENSOR (PX4's frame)."""
        sim = self.sim
        self.link.send(self.encoder.ground_truth(sim.time_us, sim.state, sim.specific_force_frd()) + self._frame_sensor)

    def run(self, duration_s: float | None = None) -> None:
        """Serve until stopped (or until `duration_s` of simulation time)."""
        if not self.wait_for_peer():
            return
        log.info("fc connected from %s", self.link.peer)
        end_us = None if duration_s is None else int(round(duration_s * 1e6))
        if self.lockstep:
            self._run_lockstep(end_us)
        else:
            self._run_realtime(end_us)

    def _run_lockstep(self, end_us: int | None) -> None:
        sim = self.sim
        while not self.stop_requested and (end_us is None or sim.time_us < end_us):
            self._send_frame()
            if not self._wait_controls():
                break
            controls, armed = self._pending_controls
            self._pending_controls = None
            sim.command(controls, armed)
            sim.advance_frame()

    def _run_realtime(self, end_us: int | None) -> None:
        sim = self.sim
        timeout = sim.cfg.realtime.controls_timeout_s
        t0 = time.monotonic()
        self._last_controls_wall = t0
        spun_down = False
        frame_s = 1.0 / sim.cfg.frame_rate_hz
        while not self.stop_requested and (end_us is None or sim.time_us < end_us):
            self._send_frame()
            target = t0 + (sim.time_s + frame_s) / self.speed
            while True:
                self._handle_incoming()
                now = time.monotonic()
                if now >= target or self.stop_requested:
                    break
                self.link.wait_readable(min(target - now, BLOCK_S))
            if now - target > 0.5:  # far behind (machine stalled): do not burst to catch up
                self.counters.extra["realtime_resyncs"] = self.counters.extra.get("realtime_resyncs", 0) + 1
                t0 += now - target
            if now - self._last_controls_wall > timeout:
                if not spun_down:
                    log.warning("realtime: no controls for %.2f s: motors spin down", now - self._last_controls_wall)
                    spun_down = True
                sim.set_controls([0.0] * sim.rotors.n, False)
            elif self._latest_controls is not None:
                if spun_down:
                    log.info("realtime: controls are back")
                    spun_down = False
                sim.set_controls(*self._latest_controls)
            sim.advance_frame()

    def close(self) -> None:
        imp = self.impair
        self.counters.foreign_datagrams = getattr(self.link, "foreign_datagrams", 0)
        self.counters.refused_connections = getattr(self.link, "refused_connections", 0)
        log.info(
            "plant stopped at t=%.3f s: %s, link lost=%d duplicated=%d reordered=%d",
            self.sim.time_s, self.counters.summary(), imp.lost, imp.duplicated, imp.reordered,
        )
        self.link.close()
        if self.capture is not None:
            self.capture.close()
