"""`quadsitl fly`: plant and fc as two processes over UDP, one scenario, then the log and the report.

1. Validate the whole scenario (every section) before anything starts; write it, resolved, to the
   run folder so the run can be repeated.
2. Start `quadsitl plant` (udpin on a free port) and `quadsitl fc` (udpout to it), each capturing
   what it sees; follow the captures into `flight.mcap` while they fly.
3. When the fc reports the flight done (landed), stop the plant, finish the MCAP, and write
   `metrics.json` and the figures; print a summary.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from quadsitl.common.config import ConfigError
from quadsitl.common.scenario import read_scenario
from quadsitl.tools.foxglove_live import LiveViewError, port_arg
from quadsitl.tools.runs import new_run_dir

log = logging.getLogger("quadsitl.fly")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="paper-case1", help="shipped scenario name or YAML file (default paper-case1)")
    p.add_argument("--out", default=None, help="run folder (default runs/<scenario>-<time>)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--realtime", action="store_true", help="fly in real time instead of lockstep")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key, e.g. fc.params.SMC_RHO=0.4")
    p.add_argument("--timeout", type=float, default=900.0, help="give up after this many wall seconds")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--in-process", action="store_true",
                   help="plant and fc in this one process over the in-memory link (lockstep; same outputs and truth)")
    p.add_argument("--foxglove", nargs="?", const=8765, type=port_arg, default=None, metavar="PORT",
                   help="with --realtime: serve the run live to the Foxglove app on ws://127.0.0.1:PORT (default 8765)")
    p.add_argument("--no-mcap", action="store_true",
                   help="keep the parts' captures but skip flight.mcap (`quadsitl mcap RUN_DIR` builds it later)")


@dataclass
class FlightRun:
    out: Path
    metrics: dict
    gain_line: str
    returncode: int
    flown: "Flown | None" = None


def reconcile_rates(scenario: dict) -> None:
    """In lockstep the fc ticks on frames: the plant's frame rate follows LOOP_RATE unless set.

    A loop faster than the frames cannot run (there is no newer data to tick on): refused.
    """
    loop = ((scenario.get("fc") or {}).get("params") or {}).get("LOOP_RATE")
    if loop is None:
        return
    plant = scenario.setdefault("plant", {}) or {}
    scenario["plant"] = plant
    if "frame_rate_hz" not in plant:
        plant["frame_rate_hz"] = loop
    elif loop > plant["frame_rate_hz"]:
        raise ConfigError(
            f"fc.params.LOOP_RATE: {loop:g} Hz is faster than plant.frame_rate_hz {plant['frame_rate_hz']:g} Hz; "
            "in lockstep the fc ticks on the plant's frames"
        )


def validate(scenario: dict) -> tuple[float, float, str]:
    """Build every part's config (raising ConfigError on the first bad key); (L, rho, gain check line)."""
    from quadsitl.common.vehicle import load_vehicle
    from quadsitl.fc.core import make_flight_computer
    from quadsitl.plant.config import build_plant_config

    reconcile_rates(scenario)
    plant = build_plant_config(scenario.get("plant"))
    if plant.disturbances and any(getattr(d, "type", "") == "wind" for d in plant.disturbances):
        vehicle = load_vehicle(scenario.get("vehicle") or "paper-plus")
        if vehicle.linear_drag_n_per_m_s == 0.0:
            log.warning("plant.disturbances: wind acts through drag, and vehicle %s has linear_drag_n_per_m_s = 0: "
                        "the wind will have no effect", vehicle.name)
    load_vehicle(scenario.get("vehicle") or "paper-plus")
    fc = make_flight_computer(scenario)
    bound = max((getattr(d, "bound_L", 0.0) for d in plant.disturbances), default=0.0)
    return bound, fc.params["SMC_RHO"], fc.gain_check.describe()


def _yield_cpu() -> None:
    """Run this process (the recorder) only on CPU time the plant and the fc leave idle."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            pass


def _restore_cpu() -> None:
    """Back to normal scheduling (needs privileges to leave SCHED_IDLE; otherwise it stays idle)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        log.debug("could not leave idle scheduling; the report is written at idle priority")


def _raise_interrupt(signum, _frame) -> None:
    """SIGINT or SIGTERM: stop the parts and write what there is. Only the first one counts: later
    ones are ignored at once, so a second Ctrl-C cannot cut the stop (and the log) short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def _hold_interrupts():
    """Ignore SIGINT while the parts are stopped and the log written; returns the handler to restore."""
    try:
        return signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (a library caller): nothing to hold
        return signal.getsignal(signal.SIGINT)


def _alive(proc: subprocess.Popen) -> bool:
    """True while the part runs (it is reaped by _stop, with os.wait4 for its resource usage)."""
    try:
        with open(f"/proc/{proc.pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _die_with_parent() -> None:
    """In the child: ask Linux to send SIGTERM if `fly` dies, so no part is ever orphaned."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the parts still stop on SIGINT from fly
        pass


def _start(args: list[str], log: Path) -> subprocess.Popen:
    with open(log, "w") as err:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            [sys.executable, "-m", "quadsitl.tools.cli", *args],
            stdout=subprocess.PIPE, stderr=err, text=True,  # in the caller's folder: its relative paths hold
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, preexec_fn=_die_with_parent,
        )


def _first_line(proc: subprocess.Popen, timeout_s: float) -> str:
    """The first line a part prints (its link), or '' if it says nothing in time."""
    import select

    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


class FlightError(RuntimeError):
    """A part could not be started."""


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[int, float]:
    """Stop a part (SIGINT, then SIGKILL); returns its exit code and peak resident memory in MB."""
    if proc.returncode is None:
        try:
            os.kill(proc.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                proc.returncode = os.waitstatus_to_exitcode(status)
                proc.peak_rss_mb = usage.ru_maxrss / 1024.0  # kB on Linux
                break
            if time.monotonic() > deadline:
                proc.kill()
                deadline += timeout
            time.sleep(0.01)
    return proc.returncode, getattr(proc, "peak_rss_mb", math.nan)


@dataclass
class Flown:
    """How the parts ended: exit codes, peak memory in MB, wall seconds from first frame to landing."""

    fc_rc: int
    plant_rc: int
    rss: dict
    wall_s: float
    sim_s: float | None  # the fc's own account of the flight's simulated length; None: use the truth's
    interrupted: bool
    timed_out: bool
    start: float  # monotonic time the parts started flying
    cores: dict | None  # core sharing (tools/cores.py), when it watched
    error: str = ""  # in one process: why the flight stopped early, if it crashed


def fly(scenario_arg: str, out: Path | None = None, seed: int = 0, realtime: bool = False,
        overrides: list[str] = (), timeout_s: float = 900.0, figures: bool = True, echo=print,
        mcap: bool = True, in_process: bool = False, foxglove_port: int | None = None) -> FlightRun:
    """Fly one scenario end to end; raises ConfigError for a bad scenario before starting anything.

    `in_process`: the same plant and fc in this process, over the in-memory link (tools/inprocess.py);
    the same outputs and, for the same scenario and seed, the same ground truth. Lockstep only.
    """
    from quadsitl.tools.metrics import load_floats, write_metrics

    if in_process and realtime:
        raise ConfigError("--in-process flies lockstep only: realtime (and ground stations) need the two processes")
    if foxglove_port is not None and not realtime:
        raise ConfigError("--foxglove is a live view: it needs --realtime (a lockstep run's flight.mcap opens in Foxglove)")
    scenario = read_scenario(scenario_arg, list(overrides))
    bound_L, rho, gain_line = validate(scenario)
    name = scenario.get("name", "scenario")
    out = Path(out).resolve() if out else new_run_dir(name)
    live = None  # the live view's port is taken (or refused) before the run folder is made
    if foxglove_port is not None:
        from quadsitl.tools.foxglove_live import FoxgloveLive

        try:
            live = FoxgloveLive(port=foxglove_port)
        except LiveViewError as exc:
            raise ConfigError(str(exc)) from None
        echo(f"Foxglove live view on ws://127.0.0.1:{live.port}")
    scenario_file = out / "scenario.yaml"
    try:
        out.mkdir(parents=True, exist_ok=True)
        scenario_file.write_text(yaml.safe_dump(scenario, sort_keys=False))
    except OSError as exc:  # an --out that cannot be written: said before anything starts
        if live is not None:
            live.close()
        raise ConfigError(f"run folder {out}: cannot be written: {exc.strerror or exc}") from None
    echo(f"flying {name} (seed {seed}, {'realtime' if realtime else 'lockstep'}"
         f"{', in one process' if in_process else ''}) -> {out}")
    if "NOT Hurwitz" in gain_line:
        echo(f"warning: {gain_line}: motion on s = 0 diverges")

    from quadsitl.tools.recorder import McapRecorder

    # the MCAP is opened at once (a killed run leaves a readable start; `quadsitl mcap` rebuilds the rest)
    recorder = McapRecorder(out / "flight.mcap", [out / "plant.cap", out / "fc.cap"], live=live)
    try:
        if in_process:
            from quadsitl.common.capture import CaptureWriter

            flown = _fly_in_process(read_scenario(str(scenario_file), []), out, seed, timeout_s, echo,
                                    (CaptureWriter(out / "plant.cap"), CaptureWriter(out / "fc.cap")))
        else:
            flown = _fly_processes(scenario_file, out, seed, realtime, timeout_s, echo, recorder)
    except BaseException:  # the parts never flew (FlightError): no MCAP to keep
        recorder.abandon()
        raise
    finally:
        if live is not None:
            live.close()
    recorded = time.monotonic()
    _record(recorder, mcap or realtime, echo)
    logged = time.monotonic()
    _write_tlog(out, flown, echo)
    after = {"mcap_seconds": logged - recorded, "tlog_seconds": time.monotonic() - logged}  # after landing

    truth = load_floats(out / "plant.cap", "plant/truth")
    internals = load_floats(out / "fc.cap", "fc/internals")
    loop = load_floats(out / "fc.cap", "fc/loop")
    metrics = _metrics(truth, internals, loop, bound_L, rho, scenario, seed, realtime, gain_line, flown)
    wall = metrics["wall"]
    wall.update(after)
    metrics["outcome"] = _outcome(flown, metrics)
    write_metrics(out / "metrics.json", metrics)  # strict JSON: a non-finite number is null
    files = []
    if figures and truth.t_us.size and internals.t_us.size:
        from quadsitl.tools.figures import make_figures

        files = make_figures(truth, internals, out, name, bound_L)
    rc = 130 if flown.interrupted else (0 if flown.fc_rc == 0 and flown.plant_rc == 0 and not flown.timed_out else 1)
    if rc == 1:
        logs = f"{out / 'flight.log'}" if in_process else f"{out / 'fc.log'}, {out / 'plant.log'}"
        echo(f"a part failed (fc exit {flown.fc_rc}, plant exit {flown.plant_rc}); logs: {logs}")
    wall["total_seconds"] = time.monotonic() - flown.start
    write_metrics(out / "metrics.json", metrics)  # strict JSON: a non-finite number is null
    echo(summary(metrics, out, len(files), recorder.messages))
    return FlightRun(out, metrics, gain_line, rc, flown)


def _outcome(flown: Flown, metrics: dict) -> str:
    """metrics.json's one-word account, as `quadsitl runs` lists it."""
    if flown.interrupted:
        return "interrupted"
    if flown.timed_out:
        return "timed out"
    if flown.fc_rc != 0 or flown.plant_rc != 0:
        return "a part failed"
    return "diverged" if metrics["diverged"] else "ok"


def _record(recorder, mcap: bool, echo) -> None:
    """flight.mcap finished from the parts' captures (or dropped: `--no-mcap`)."""
    if mcap:
        recorder.finish()
        for problem in recorder.problems():  # a part killed mid-record, or a damaged capture
            echo(f"note: {problem}")
    else:
        recorder.abandon()


def _write_tlog(out: Path, flown, echo) -> None:
    """flight.tlog: the fc's ground link, the telemetry a ground station would have heard (HEARTBEAT, ATTITUDE,
    GLOBAL_POSITION_INT, ...), which MAVExplorer, MAVProxy and QGroundControl replay; sim.tlog: the sim link
    both ways, as the plant heard and sent it. Stamped from the run's wall-clock start plus its capture time."""
    from quadsitl.common.tlog import captures_to_tlog

    epoch_s = time.time() - (time.monotonic() - flown.start)
    for name, capture, prefix in (("flight.tlog", "fc.cap", "gcs/"), ("sim.tlog", "plant.cap", "sim/")):
        try:
            n = captures_to_tlog([out / capture], out / name, prefix, epoch_s)
        except OSError as exc:
            echo(f"note: {name} not written: {exc}")
            continue
        if n == 0:
            (out / name).unlink(missing_ok=True)


def _fly_processes(scenario_file: Path, out: Path, seed: int, realtime: bool, timeout_s: float, echo,
                   recorder) -> Flown:
    """`quadsitl plant` and `quadsitl fc` as processes over UDP, each capturing what it sees, until the fc exits;
    in realtime `recorder` follows the captures live."""
    from quadsitl.tools.cores import CoreShare

    clock = ["--realtime"] if realtime else []
    plant = _start(["plant", "--scenario", str(scenario_file), "--link", "udpin:127.0.0.1:0", "--seed", str(seed),
                    "--capture", str(out / "plant.cap"), *clock], out / "plant.log")
    line = _first_line(plant, 60.0)
    m = re.search(r"udpin:127\.0\.0\.1:(\d+)", line)
    if not m:
        _stop(plant)
        raise FlightError(f"the plant did not start; {out / 'plant.log'} says:\n{(out / 'plant.log').read_text()}")
    port = int(m.group(1))
    try:
        fc = _start(["fc", "--scenario", str(scenario_file), "--sim-link", f"udpout:127.0.0.1:{port}",
                     "--capture", str(out / "fc.cap"), "--exit-when-done", "--seed", str(seed), *clock], out / "fc.log")
    except BaseException:
        _stop(plant)
        raise
    # In lockstep the two parts use both cores and the speed is theirs: the recorder converts the
    # captures once they are done (the same CPU time, after instead of in between). In realtime it
    # follows them live, on CPU time the parts leave idle. Either way the parts flush their captures
    # as they go, so a killed run keeps them (`quadsitl mcap RUN_DIR` rebuilds the MCAP).
    live = recorder if realtime else None
    if realtime:
        _yield_cpu()
    cores = None if realtime else CoreShare.start([plant.pid, fc.pid])  # lockstep: one core when the machine is busy
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    previous_int = signal.signal(signal.SIGINT, _raise_interrupt)
    start = time.monotonic()
    interrupted = timed_out = False
    try:
        while _alive(fc):
            if not _alive(plant):
                break
            if time.monotonic() - start > timeout_s:
                echo(f"timeout after {timeout_s:g} s of wall time")
                timed_out = True
                break
            if live is None:
                time.sleep(0.05)  # lockstep: the recorder waits for the landing (see above)
                if cores is not None:
                    cores.poll(time.monotonic())
            elif live.poll_held() == 0:
                time.sleep(0.02)
    except KeyboardInterrupt:
        interrupted = True
        echo("interrupted: stopping the plant and the fc")
    finally:
        wall = time.monotonic() - start
        _hold_interrupts()  # a Ctrl-C while stopping must not cut the stop (and the log) short
        fc_rc, fc_rss = _stop(fc)
        plant_rc, plant_rss = _stop(plant)
        signal.signal(signal.SIGTERM, previous_term)
        signal.signal(signal.SIGINT, previous_int)
        if cores is not None:
            cores.stop(time.monotonic())
        if live is not None:
            _restore_cpu()
    said = re.search(r"fc: flew ([0-9.]+) s of simulation in ([0-9.]+) s", fc.stdout.read() or "")
    sim_s = None
    if said:  # the fc's own account: first frame to landing, without process start-up
        sim_s, wall = float(said.group(1)), float(said.group(2))
    return Flown(fc_rc, plant_rc, {"plant": plant_rss, "fc": fc_rss}, wall, sim_s, interrupted, timed_out, start,
                 cores.report() if cores is not None else None)


def _fly_in_process(scenario: dict, out: Path | None, seed: int, timeout_s: float, echo, captures) -> Flown:
    """The same parts in this process over the in-memory link, in lockstep, writing to `captures` (plant's,
    fc's); their log in out/flight.log (with no `out`, in the caller's log only)."""
    import resource

    from quadsitl.tools.inprocess import InProcessFlight

    root = logging.getLogger("quadsitl")
    handler, quiet = None, []
    if out is not None:
        handler = logging.FileHandler(out / "flight.log")
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
        quiet = [(h, h.level) for h in root.handlers]  # the parts' lines go to flight.log, as to fc.log and plant.log
        for h, _ in quiet:
            h.setLevel(max(h.level, logging.WARNING))
        root.addHandler(handler)
    start = time.monotonic()
    interrupted = timed_out = False
    fc_rc, error = 0, ""
    try:
        flight = InProcessFlight.from_scenario(scenario, seed, plant_capture=captures[0], fc_capture=captures[1],
                                               exit_when_done=True)
        try:
            timed_out = not flight.fly_to_end(timeout_s)
            if timed_out:
                echo(f"timeout after {timeout_s:g} s of wall time")
        except KeyboardInterrupt:
            interrupted = True
            echo("interrupted: writing what there is")
        except Exception as exc:
            log.exception("the in-process flight crashed at t=%.3f s", flight.plant.sim.time_s)
            fc_rc, error = 1, f"crashed at t={flight.plant.sim.time_s:.3f} s: {type(exc).__name__}: {exc}"
        finally:
            f = flight.fc
            wall = f.flight_wall_s() or (time.monotonic() - start)
            end_us = f.done_at_us if f.done_at_us is not None else max(f.decoder.clock_us, 0)
            f.close(say_flown=False)
            flight.plant.close()
    finally:
        if handler is not None:
            root.removeHandler(handler)
            handler.close()
        for h, level in quiet:
            h.setLevel(level)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
    # the simulated length as the fc process says it (to the ms), so both ways report the same figure
    return Flown(fc_rc, 0, {"process": rss}, wall, round(end_us * 1e-6, 3), interrupted, timed_out, start, None,
                 error=error)


def flight_metrics(scenario_arg: str, overrides: list[str] = (), seed: int = 0,
                   timeout_s: float = 900.0) -> tuple[dict, Flown]:
    """An in-process lockstep flight that writes nothing: metrics.json's content from the flight's own
    arrays (common/capture.py FloatCapture), and how it ended. For sweep points; ConfigError as `fly`."""
    from quadsitl.common.capture import FloatCapture
    from quadsitl.tools.metrics import memory_floats

    scenario = read_scenario(scenario_arg, list(overrides))
    bound_L, rho, gain_line = validate(scenario)
    scenario = yaml.safe_load(yaml.safe_dump(scenario, sort_keys=False))  # as the parts read it from a run folder
    plant_cap, fc_cap = FloatCapture(), FloatCapture()
    flown = _fly_in_process(scenario, None, seed, timeout_s, lambda *_: None, (plant_cap, fc_cap))
    metrics = _metrics(memory_floats(plant_cap, "plant/truth"), memory_floats(fc_cap, "fc/internals"),
                       memory_floats(fc_cap, "fc/loop"), bound_L, rho, scenario, seed, False, gain_line, flown)
    return metrics, flown


def _metrics(truth, internals, loop, bound_L: float, rho: float, scenario: dict, seed: int, realtime: bool,
             gain_line: str, flown: Flown) -> dict:
    """metrics.json's content: tools/metrics.py's figures, what was flown, and the wall-clock account."""
    from quadsitl.tools.metrics import compute_metrics

    metrics = compute_metrics(truth, internals, loop, bound_L, rho)
    metrics["scenario"] = scenario.get("name", "scenario")
    metrics["seed"] = seed
    metrics["clock"] = "realtime" if realtime else "lockstep"
    metrics["gain_check"] = gain_line
    metrics["controller"] = (scenario.get("fc") or {}).get("controller", "smc")
    wall = metrics.setdefault("wall", {})
    sim_s = flown.sim_s if flown.sim_s is not None else metrics["sim_seconds"]
    wall["seconds"] = flown.wall_s
    wall["flight_sim_seconds"] = sim_s
    wall["real_time_factor"] = sim_s / flown.wall_s if flown.wall_s > 0 else math.nan
    wall["peak_rss_mb"] = flown.rss
    wall["processes"] = 2 if "plant" in flown.rss else 1
    if flown.cores is not None:
        wall["core_sharing"] = flown.cores
    return metrics


def summary(m: dict, out: Path, n_figures: int, n_messages: int) -> str:
    w = m.get("wall", {})
    d = m["disturbance"]
    tr = m.get("tracking", {})
    whole, transient, steady = (tr.get(k, {}) for k in ("whole", "transient", "steady"))
    nan = float("nan")

    def h(win: dict, kind: str) -> float:
        return (win.get(kind) or {}).get("horizontal", nan)

    rms = m["tracking_rms_m"]
    ch = m.get("chattering", {})
    sw = ch.get("switching_rate_hz", {})
    return "\n".join([
        f"{m['scenario']}: {w.get('flight_sim_seconds', m['sim_seconds']):.1f} s simulated in {w.get('seconds', nan):.2f} s "
        f"({w.get('real_time_factor', nan):.1f}x real time, {m['clock']})",
        f"  {m['gain_check']}",
        f"  tracking error, horizontal: transient (t = 0..{m['window']['from_trajectory_s']:g} s) peak {h(transient, 'peak_m'):.4f} m; "
        f"steady (t = {m['window']['from_trajectory_s']:g}..{m['window']['to_trajectory_s']:.0f} s) RMS {h(steady, 'rms_m'):.4f} m, "
        f"max {h(steady, 'peak_m'):.4f} m; whole trajectory RMS {h(whole, 'rms_m'):.4f} m",
        f"  steady per axis: x {rms['x']:.4f}, y {rms['y']:.4f}, z {rms['z']:.4f} m RMS; "
        + (f"switching {sw.get('x', nan):.1f} / {sw.get('y', nan):.1f} sign changes per s (x / y), "
           if math.isfinite(sw.get("x", nan)) else "")
        + f"actuator activity {ch.get('actuator_activity_per_s', nan):.3f} /s",
        f"  final error {m['final_error_m']:.4f} m; diverged: {'yes' if m['diverged'] else 'no'}; "
        f"max tilt {math.degrees(m['max_tilt_rad']):.1f} deg",
        f"  disturbance |gamma| <= {d['max_abs_gamma_applied']:.3f} (L = {d['bound_L']:g})"
        + (f", rho = {d['rho']:g}: {'rho > L' if d['rho_exceeds_L'] else 'rho <= L'}"
           if m.get("controller", "smc") == "smc" else f"; controller {m['controller']}"),
        (f"  wrote {out / 'flight.mcap'} ({n_messages} messages), " if n_messages else "  wrote captures (no MCAP), ")
        + f"metrics.json, {n_figures} figures "
        f"({w.get('total_seconds', nan):.1f} s in all)",
    ])


def main(args: argparse.Namespace) -> int:
    from quadsitl.common.runtime import setup_logging

    setup_logging("fly")
    try:
        run = fly(args.scenario, Path(args.out) if args.out else None, args.seed, args.realtime, args.set,
                  args.timeout, not args.no_figures, mcap=not args.no_mcap, in_process=args.in_process,
                  foxglove_port=args.foxglove)
    except ConfigError as exc:
        print(f"quadsitl fly: {exc}", file=sys.stderr)
        return 2
    except FlightError as exc:
        print(f"quadsitl fly: {exc}", file=sys.stderr)
        return 1
    return run.returncode
