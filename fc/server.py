"""The fc process loop: sim link in, controls out, telemetry to the ground link; the owner of time.

Lockstep: each received frame (a HIL_SENSOR of instance 0 that moves the clock forward: PX4's rule,
fc/wire.py) advances the fc's clock to its time_usec; the control tick runs when the clock reaches
the next tick time; every frame is answered, once the datagram (or stream chunk) it came in has been
read, with HIL_ACTUATOR_CONTROLS carrying that time_usec. Waiting polls briefly, then blocks.
Realtime: a deadline scheduler on the monotonic clock (fc/scheduler.py) runs the tick at a fixed rate
on the newest data and sends controls each tick.

This module, fc/link_answers.py (a REQUEST_MESSAGE's Unix time) and fc/app.py are the only places in fc/ that
read the wall clock. Ground messages are answered by fc/link_answers.py and fc/ground.py; this module runs the loops.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass

from quadsitl.common.runtime import SpinBudget
from quadsitl.common.capture import CaptureWriter
from quadsitl.common.fastmav import BadData, FastPacker, FastParser, Lazy, Skipped, Unknown, fast_type, is_bad, is_unknown
from quadsitl.common.mav import FC_COMPONENT, FC_SYSTEM, mavlink
from quadsitl.common.ratelog import Throttle
from quadsitl.common.transport import Link, LinkError
from quadsitl.fc.core import INTERNAL_FIELDS, FlightComputer, TickResult, internals_of
from quadsitl.fc.flight import GIVE_UP_AFTER_S
from quadsitl.fc.link_answers import LinkAnswers
from quadsitl.fc.scheduler import DeadlineTicker, LockstepTicker, LoopStats, MissedTicks
from quadsitl.fc.ground import GroundServices
from quadsitl.fc.telemetry import Status, Telemetry
from quadsitl.fc.wire import SimDecoder, actuator_controls

log = logging.getLogger("quadsitl.fc")
FAST_TYPES = frozenset([*(fast_type(n) for n in SimDecoder.FAST), Lazy])

BLOCK_S = 0.2
WARN_EVERY_S = 5.0
LINGER_S = 0.5  # keep answering this long (sim time) after the flight is done
# Ground traffic must not starve control (a flood of junk once pushed a hovering vehicle 5-17 m off):
# each tick handles at most GCS_BUDGET_MESSAGES ground messages (and, in realtime, at most GCS_SLICE_S
# of work). Datagrams wait unparsed in a backlog of GCS_BACKLOG_DATAGRAMS (a burst, such as a ground
# station's connect, is answered over the next ticks); what overflows it is read away, dropped and
# counted, so a flood can neither queue stale commands for seconds nor grow memory.
GCS_BUDGET_MESSAGES = 16
GCS_DRAIN_DATAGRAMS = 512
GCS_BACKLOG_DATAGRAMS = 256
GCS_BACKLOG_MESSAGES = 256
GCS_SLICE_S = 0.001
PLANT_SILENT_S = 0.5  # realtime: no frame for this long and the fc says so and stops pretending (fc/health.py)
LOOP_FIELDS = ("ticks", "skipped", "period_err_p50_us", "period_err_p99_us", "period_err_max_us",
               "compute_p50_us", "compute_p99_us", "compute_max_us")


@dataclass
class FcCounters:
    frames: int = 0
    rx_messages: int = 0
    bad_packets: int = 0
    unknown_messages: int = 0
    refused_readings: int = 0
    gcs_rejected: int = 0
    gcs_dropped: int = 0  # over the per-tick budget: read and dropped unparsed, or backlog overflow
    handler_errors: int = 0  # a message whose handling raised (a bug: logged with its traceback)

    def summary(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.__dict__.items())


def _without_keys(data: bytes, msgs: list) -> bytes:
    """A ground datagram as it may be logged: a SETUP_SIGNING's secret key never goes into a capture."""
    if not any(m.get_type() == "SETUP_SIGNING" for m in msgs):
        return data
    return b"".join(bytes(m.get_msgbuf()) for m in msgs if hasattr(m, "get_msgbuf") and m.get_type() != "SETUP_SIGNING")


class FcServer:
    def __init__(
        self,
        fc: FlightComputer,
        sim_link: Link,
        gcs_link: Link | None = None,
        *,
        lockstep: bool = True,
        capture: CaptureWriter | None = None,
        exit_when_done: bool = False,
        params_file: str | None = None,
        seed: int = 0,
    ) -> None:
        self.fc = fc
        self.sim_link = sim_link
        self.gcs_link = gcs_link
        self.lockstep = lockstep
        self.capture = capture
        self.exit_when_done = exit_when_done
        self.packer_sim = FastPacker(FC_SYSTEM, FC_COMPONENT)
        self.parser = FastParser(SimDecoder.FAST, stream=sim_link.is_stream, skip=SimDecoder.SKIP, lazy=SimDecoder.LAZY)
        self.gcs_packer = FastPacker(FC_SYSTEM, FC_COMPONENT)
        self.telemetry = Telemetry(self.gcs_packer, fc.home)
        self.gcs_parser = FastParser(stream=gcs_link.is_stream) if gcs_link is not None else None
        self.ground = GroundServices(fc, self.gcs_packer, fc.home, params_file)
        self.params, self.commands = self.ground.params, self.ground.commands
        self.decoder = SimDecoder(fc, fc.home, seed)
        self.throttle = Throttle(log)
        self.link_answers = LinkAnswers(self)  # TIMESYNC, PING, REQUEST_MESSAGE, ... (fc/link_answers.py)
        self._gcs_datagrams: deque[bytes] = deque()  # read, not parsed yet
        self._gcs_messages: deque = deque()  # parsed, not handled yet
        self.rate_hz = fc.params["LOOP_RATE"]
        self.stats = LoopStats()
        self.counters = FcCounters()
        self.stop_requested = False
        self.last: TickResult | None = None
        self.controls: list[float] = [0.0] * fc.mixer.n
        self.armed = False
        self._was_armed = False
        self._armed_utc_us = self._takeoff_utc_us = 0
        self.done_at_us: int | None = None
        self._next_idle_hb = 0.0
        self.ticker: LockstepTicker | DeadlineTicker | None = None
        self.missed = MissedTicks(fc.timing.missed_tick_probability, seed)  # injected overruns (fc/scheduler.py)
        self.first_frame_wall: float | None = None  # monotonic seconds of the first frame answered
        self._last_frame_wall: float | None = None  # realtime: when a frame last moved the clock
        self._restarts_seen = 0
        self.done_wall: float | None = None
        if capture is not None:
            self._ch_internals = capture.channel("fc/internals", "floats", INTERNAL_FIELDS)
            self._ch_gcs = capture.channel("gcs/fc_to_gcs")
            self._ch_gcs_rx = capture.channel("gcs/gcs_to_fc")
            self._ch_loop = capture.channel("fc/loop", "floats", LOOP_FIELDS)

    # ------------------------------------------------------------------ shared

    def _dispatch(self, data: bytes, on_frame=None) -> int:
        """Parse one datagram or chunk, in order; each frame it holds goes to `on_frame(time, believed)` as
        soon as it is read (PX4's order: what follows it belongs to the next tick, however the bytes were
        cut into chunks, so a run is the same over TCP as over UDP). Returns the frames believed."""
        return self._dispatch_messages(self.parser.parse(data), on_frame)

    def _dispatch_messages(self, msgs: list, on_frame=None) -> int:
        last = None
        believed = 0
        c = self.counters
        dec = self.decoder
        restarts = dec.restarts
        for m in msgs:
            kind = type(m)
            if kind is BadData or (kind not in FAST_TYPES and is_bad(m)):
                c.bad_packets += 1
            elif kind is Unknown or (kind not in FAST_TYPES and is_unknown(m)):
                c.unknown_messages += 1
            else:
                c.rx_messages += 1
                try:
                    if kind is not Skipped and dec.handle(m) and last != (dec.frame_us, dec.frame_ok):
                        last = (dec.frame_us, dec.frame_ok)  # a frame shown twice in one read is answered once
                        believed += dec.frame_ok
                        if on_frame is not None:
                            on_frame(*last)
                except Exception:  # the last line: a bug, never the way input is refused
                    self._bug(f"sim_{m.get_type()}", f"sim message {m.get_type()} raised (dropped)")
        c.refused_readings = dec.refused
        if dec.restarts != restarts:
            log.warning("the plant's clock went back to t=%.3f s: plant restarted; following it", dec.clock_us * 1e-6)
        return believed

    def answerer(self, due):
        """Lockstep: what answers each frame as it is read. A believed one runs the tick when `due(t)` says
        so; any other is answered with the standing controls (a lockstep plant is never left waiting)."""
        def answer_frame(t: int, believed: bool) -> None:
            if believed:
                if self.decoder.restarts != self._restarts_seen:  # the ticker follows a restarted plant
                    self._restarts_seen = self.decoder.restarts
                    if isinstance(self.ticker, LockstepTicker):
                        self.ticker.next_tick_us = None
                self.counters.frames += 1
                self.answer(t, due(t), 0.0, True)
            else:
                self.sim_link.send(actuator_controls(self.packer_sim, t, self.controls, self.armed, True))
        return answer_frame

    def answer(self, t_us: int, tick: bool, period_error_s: float, lockstep: bool) -> None:
        """Run the tick (if due), send the controls, then do what can wait until they are sent."""
        if self.first_frame_wall is None:
            self.first_frame_wall = time.monotonic()
        if tick and self.missed.probability and self.missed.drops():
            tick = False  # an injected overrun: this tick does not run, the previous controls stand
        if tick:
            start = time.perf_counter()
            r = self.fc.step(t_us, drain_later=True)
            compute = time.perf_counter() - start
            self.last = r
            self.controls, self.armed = r.controls, r.armed
        self.sim_link.send(actuator_controls(self.packer_sim, t_us, self.controls, self.armed, lockstep))
        if tick:
            self.fc.finish_tick()  # the battery: after the send, before anything reads it
            self.stats.add(period_error_s, compute)
        # off the critical path: delayed-source fusion, the ground link, the log, telemetry
        self.decoder.fuse_deferred()
        if self.gcs_link is not None:
            self._serve_gcs(t_us)
            if self.ground.sim_outbox:  # commands for the plant (injected failures)
                self.sim_link.send(b"".join(self.ground.sim_outbox))
                self.ground.sim_outbox.clear()
        commander = self.fc.commander
        if tick and (commander.events or commander.reached or self.ground.missions.uploading
                     or commander.mission.items or self.ground.mode_changed):
            out = self.ground.drain(t_us)  # logged here too: without a ground link the log is the only reader
            if self.gcs_link is not None:
                self._to_gcs(t_us, out)
        if tick:
            if self.capture is not None:
                self.capture.floats(self._ch_internals, t_us, internals_of(r))
            if commander.done and self.done_at_us is None:
                self.done_at_us = t_us
                self.done_wall = time.monotonic()
                plan = commander.plan
                if plan is not None and plan.gave_up:
                    log.warning("no landing detected %.0f s after the landing reference ended (diverged?): motors off, "
                                "run over at t=%.3f s", GIVE_UP_AFTER_S, t_us * 1e-6)
                else:
                    log.info("flight done at t=%.3f s (phase %s)", t_us * 1e-6, r.setpoint.phase)
        self._publish(t_us, t_us if lockstep else int(time.monotonic() * 1e6))

    def _bug(self, kind: str, text: str) -> None:
        """An exception where input should have been refused: counted, the first of each kind logged with
        its traceback (the fuzzer looks for them), later ones rate-limited; the loop goes on."""
        self.counters.handler_errors += 1
        if kind not in self.throttle.counts:
            self.throttle.counts[kind] = 1
            log.exception("%s; the loop goes on", text)
        else:
            self.throttle(kind, "%s", text)

    def status(self) -> Status:
        c = self.fc.commander
        armed, landed_state = c.is_armed, c.landed_state
        if armed != self._was_armed:  # FLIGHT_INFORMATION's times (wall-clock UTC, as PX4 takes them from GPS)
            self._was_armed = armed
            self._armed_utc_us = int(time.time() * 1e6) if armed else 0
            self._takeoff_utc_us = 0
        if armed and not self._takeoff_utc_us and landed_state == mavlink.MAV_LANDED_STATE_IN_AIR:
            self._takeoff_utc_us = int(time.time() * 1e6)
        return Status(c.custom_mode, armed, landed_state, c.mission.current, len(self.ground.missions.items),
                      c.home_ned, self._armed_utc_us, self._takeoff_utc_us, self.ground.intended_custom_mode)

    def _serve_gcs(self, t_us: int) -> None:
        """Answer what the ground sent, within the per-tick budget (see GCS_BUDGET_MESSAGES)."""
        link, datagrams, msgs, c = self.gcs_link, self._gcs_datagrams, self._gcs_messages, self.counters
        dropped = c.gcs_dropped
        for _ in range(GCS_DRAIN_DATAGRAMS):
            data = link.recv_one()
            if data is None:
                break
            if len(datagrams) < GCS_BACKLOG_DATAGRAMS:
                datagrams.append(data)
            else:
                c.gcs_dropped += 1
        slice_end = None if self.lockstep else time.perf_counter() + GCS_SLICE_S
        handled = 0
        while handled < GCS_BUDGET_MESSAGES and (msgs or datagrams):
            if not msgs:
                data = datagrams.popleft()
                parsed = self.gcs_parser.parse(data)
                if self.capture is not None:
                    self.capture.raw(self._ch_gcs_rx, t_us, _without_keys(data, parsed))
                msgs.extend(parsed)
                while len(msgs) > GCS_BACKLOG_MESSAGES:  # one datagram packed with thousands of messages
                    msgs.pop()
                    c.gcs_dropped += 1
                continue
            m = msgs.popleft()
            handled += 1
            try:
                out = self.link_answers.answer(m, t_us)
            except Exception:  # the last line: a bug, never the way input is refused
                self._bug(f"ground_{m.get_type()}", f"ground message {m.get_type()} raised (dropped)")
                continue
            if out:
                self._to_gcs(t_us, out)
            if slice_end is not None and time.perf_counter() > slice_end:
                break  # the rest waits for the next tick
        if c.gcs_dropped != dropped:
            self.throttle("gcs_over_budget", "ground traffic over the per-tick budget: %d datagrams dropped so far",
                          c.gcs_dropped)

    def _idle_heartbeat(self) -> None:
        """No frames from the plant: keep the ground stations seeing us, 1 Hz of wall time."""
        now = time.monotonic()
        if now < self._next_idle_hb:
            return
        self._next_idle_hb = now + 1.0
        self._to_gcs(max(self.decoder.clock_us, 0), [self.telemetry.heartbeat(self.status())])

    def _publish(self, t_us: int, sched_us: int) -> None:
        """The telemetry streams that are due (heartbeat also to the plant), and the loop record.

        Messages carry the fc's time t_us; they are scheduled on sched_us: simulation time in lockstep,
        the wall clock in realtime (so a slowed-down plant still gives ground stations 1 Hz heartbeats).
        """
        names = self.telemetry.due(sched_us)
        if not names:
            return
        if self.gcs_link is None and not getattr(self.capture, "keeps_raw", True):
            names = [n for n in names if n in ("HEARTBEAT", "NAMED_VALUE_FLOAT")]  # nobody would read the rest
            if not names:
                return
        est = self.fc.state()
        status = self.status()
        ctl = self.last.control if self.last else None
        thrust = ctl.thrust_n / (self.fc.mixer.f_max * self.fc.mixer.n) if ctl is not None else 0.0
        out: list[bytes] = []
        for name in names:
            if name == "HEARTBEAT":
                hb = self.telemetry.heartbeat(status)
                self.sim_link.send(hb)
                out.append(hb)
            elif name == "NAMED_VALUE_FLOAT":
                s = self.stats.summary()
                out.extend(self.telemetry.loop_stats(t_us, s, self._skipped()))
                if self.capture is not None:
                    self.capture.floats(self._ch_loop, t_us, (
                        s["ticks"], s["missed_deadlines"] + self._skipped(), s["period_error_p50_us"],
                        s["period_error_p99_us"], s["period_error_max_us"], s["compute_p50_us"],
                        s["compute_p99_us"], s["compute_max_us"]))
            else:
                try:
                    out.extend(self.telemetry.build(name, t_us, est, self.last, status,
                                                    gps=self.decoder.last_gps, unix_us=int(time.time() * 1e6),
                                                    thrust_fraction=thrust, sensor=self.decoder.last_sensor,
                                                    battery=self.fc.battery.state))
                except Exception:  # the last line: a value that does not fit its field is a bug, not a crash
                    self._bug(f"telemetry_{name}", f"telemetry {name} could not be built (skipped)")
        self._to_gcs(t_us, out)

    def _skipped(self) -> int:
        return (self.ticker.skipped if self.ticker is not None else 0) + self.missed.count

    def _to_gcs(self, t_us: int, packets: list[bytes]) -> None:
        data = b"".join(packets)
        if self.gcs_link is not None:
            self.gcs_link.send(data)
        if self.capture is not None:
            self.capture.raw(self._ch_gcs, t_us, data)

    def _finished(self) -> bool:
        return (
            self.exit_when_done and self.done_at_us is not None
            and self.decoder.clock_us - self.done_at_us >= LINGER_S * 1e6
        )

    # ------------------------------------------------------------------ loops

    def run(self) -> None:
        self.sim_link.connect()
        self.sim_link.send(self.telemetry.heartbeat(self.status()))  # let a udpin plant learn us
        log.info("fc running: sim link %s, %s, loop %g Hz", self.sim_link.url, "lockstep" if self.lockstep else "realtime", self.rate_hz)
        if self.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()

    def _run_lockstep(self) -> None:
        link = self.sim_link
        self.ticker = ticker = LockstepTicker(self.rate_hz)
        answer = self.answerer(ticker.due)
        last_rx = time.monotonic()
        next_hello = last_rx + 1.0
        spin = SpinBudget()  # poll briefly, then block (none while confined to one core)
        while not self.stop_requested and not self._finished():
            one = link.recv_one()
            got = [one] if one is not None else None
            if not got:
                if not link.connected:  # tcp: the plant went away; PX4 reconnects, so do we
                    log.warning("the plant closed the connection; reconnecting to %s", link.url)
                    self.parser.reset()
                    try:
                        link.connect(timeout_s=BLOCK_S)
                        link.send(self.telemetry.heartbeat(self.status()))
                    except LinkError:
                        pass
                    continue
                now = time.monotonic()
                if now - last_rx < spin.seconds(now):
                    continue
                if not link.wait_readable(BLOCK_S):
                    if link.is_stream and self.parser.pending:  # a partial frame that never completes
                        self._dispatch_messages(self.parser.resync(), answer)
                        continue
                    if self.gcs_link is not None:  # the plant is quiet: ground stations still get answers
                        self._serve_gcs(max(self.decoder.clock_us, 0))
                        self._idle_heartbeat()
                    now = time.monotonic()
                    if now >= next_hello:  # plant not there yet, or restarted: say hello again
                        link.send(self.telemetry.heartbeat(self.status()))
                        next_hello = now + 1.0
                    if now - last_rx > WARN_EVERY_S and self.counters.frames:
                        log.warning("lockstep: no frame from the plant for %.0f s", now - last_rx)
                        last_rx = now
                continue
            for data in got:
                self._dispatch(data, answer)
            last_rx = time.monotonic()  # the spin budget starts once we have answered

    def _run_realtime(self) -> None:
        link = self.sim_link
        self.ticker = ticker = DeadlineTicker(self.rate_hz, time.monotonic())
        next_hello = time.monotonic() + 1.0
        while not self.stop_requested and not self._finished():
            # serve the link until the deadline; the last 0.5 ms is spun for precision
            while True:
                now = time.monotonic()
                remaining = ticker.deadline_s - now
                if remaining <= 0.0:
                    break
                if remaining > 0.0007:
                    if link.wait_readable(min(remaining - 0.0005, BLOCK_S)):
                        for data in link.recv():
                            self._count_frames(self._dispatch(data))
            start = time.monotonic()
            error = start - ticker.deadline_s
            for data in link.recv():
                self._count_frames(self._dispatch(data))
            self._watch_plant(start)
            if self.decoder.clock_us >= 0:
                self.answer(self.decoder.clock_us, True, error, False)
            else:
                if start >= next_hello:  # nothing from the plant yet: keep saying hello
                    link.send(self.telemetry.heartbeat(self.status()))
                    next_hello = start + 1.0
                if self.gcs_link is not None:
                    self._serve_gcs(0)
                    self._idle_heartbeat()
            ticker.after_tick(time.monotonic())

    def _count_frames(self, n: int) -> None:
        """Realtime: frames only move the clock (the tick answers on its own deadline)."""
        if n:
            self.counters.frames += n
            self._last_frame_wall = time.monotonic()

    def _watch_plant(self, now: float) -> None:
        """Realtime: a plant silent for PLANT_SILENT_S leaves the clock frozen, so every sample would look
        fresh; tell the health monitor (it says so, clears the health bits, stops position telemetry)."""
        if self._last_frame_wall is None:
            return
        silent = now - self._last_frame_wall > PLANT_SILENT_S
        if silent != self.fc.health.silent:
            if silent:
                log.warning("no frame from the plant for %.1f s: sensor data lost", now - self._last_frame_wall)
            else:
                log.info("frames from the plant again")
            self.fc.health.plant_silent(silent, self.decoder.clock_us)

    def flight_wall_s(self) -> float | None:
        """Wall seconds from the first frame to the flight's end (or to now)."""
        if self.first_frame_wall is None:
            return None
        return (self.done_wall or time.monotonic()) - self.first_frame_wall

    def close(self, say_flown: bool = True) -> None:
        """Stop: the capture closed, the flight's length and wall time said on stdout (for `quadsitl fly`)."""
        self.decoder.fuse_deferred()
        self.counters.refused_readings = self.decoder.refused
        if self.capture is not None:
            self.capture.close()
            self.capture = None
        wall = self.flight_wall_s()
        if wall is not None and say_flown:  # read by `quadsitl fly` for the real-time factor
            end_us = self.done_at_us if self.done_at_us is not None else self.decoder.clock_us
            try:
                print(f"fc: flew {end_us * 1e-6:.3f} s of simulation in {wall:.3f} s of wall time", flush=True)
            except (BrokenPipeError, OSError):
                pass  # nobody is reading stdout any more (fly was killed): the log still gets the line
        s = self.stats.summary()
        log.info(
            "fc stopped at t=%.3f s: %s; loop: ticks=%d skipped=%d period error p99=%.0f us, compute p99=%.0f us",
            self.decoder.clock_us * 1e-6, self.counters.summary(), s["ticks"], s["missed_deadlines"] + self._skipped(),
            s["period_error_p99_us"], s["compute_p99_us"],
        )
        self.sim_link.close()
        if self.gcs_link is not None:
            self.gcs_link.close()
