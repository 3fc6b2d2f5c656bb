"""`quadsitl bench ...`: speed and memory figures, each printed as a line a script can read."""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", choices=["plant", "fly", "loop", "sweep", "fuzz", "moves"], help="what to measure")
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement (plant)")
    p.add_argument("--runs", type=int, default=3, help="flights to fly (fly); the median is the figure")
    p.add_argument("--count", type=int, default=1_000_000, help="fuzzed packets per target (fuzz; default 10^6)")
    p.add_argument("--points", type=_points, default=0, metavar="N",
                   help="sweep: instead of the throughput figures, N short points and the client's memory as rows land")
    p.add_argument("--in-process", action="store_true",
                   help="fly: the flight in this one process over the in-memory link; prints the time per frame")
    p.add_argument("--busy", type=_busy_count, default=0, metavar="N",
                   help="fly: fly again with both parts on one core, then beside N busy background processes (0..64); "
                        "all three figures")


def _whole(flag: str, lo: int, hi: int):
    """An argparse type: a whole number in lo..hi for `flag`, refused with its name otherwise."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: not a whole number") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"{flag} {n}: outside {lo}..{hi}")
        return n
    return parse


_busy_count = _whole("--busy", 0, 64)  # more busy processes is a fork bomb, not a measurement
_points = _whole("--points", 0, 100_000)  # 0: the throughput bench


def bench_scenario() -> dict:
    """The paper-case1 plant section: default sensors, the paper disturbance (and it costs what it costs)."""
    from quadsitl.common.scenario import read_scenario

    return read_scenario("paper-case1")


def _peak_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def bench_plant(seconds: float) -> None:
    from quadsitl.plant.app import build_simulator
    from quadsitl.plant.wire import WireEncoder
    from quadsitl.common.fastmav import FastPacker
    from quadsitl.tools.standin import StandInFc

    scenario = bench_scenario()
    scenario.setdefault("plant", {})["initial"] = {"position_ned_m": [0.0, 0.0, -1000.0]}  # airborne throughout

    def core_rate(use_c: bool) -> float:
        sim = build_simulator(None, scenario, seed=1)
        sim.body.use_c = sim.rotors.use_c = use_c and sim.body.use_c
        sim.set_controls([sim.vehicle.hover_control] * sim.rotors.n, True)
        t0 = time.perf_counter()
        for _ in range(frames):
            sim.advance_frame()
            sim.deliveries()
        return frames * sim.steps_per_frame / (time.perf_counter() - t0)

    sim = build_simulator(None, scenario, seed=1)
    hover = sim.vehicle.hover_control
    frames = int(seconds * sim.cfg.frame_rate_hz)
    core = core_rate(True)
    python_only = core_rate(False)

    sim = build_simulator(None, scenario, seed=1)
    sim.set_controls([hover] * sim.rotors.n, True)
    enc = WireEncoder(FastPacker(1, 51), sim.cfg.home)
    t0 = time.perf_counter()
    for _ in range(frames):
        sim.advance_frame()
        enc.sensor_messages(sim.deliveries())
        enc.ground_truth(sim.time_us, sim.state, sim.body.specific_force_frd(sim.state, sim.last_inputs))
    coded = frames * sim.steps_per_frame / (time.perf_counter() - t0)
    print(f"physics steps/s: {core:.0f}  (1 kHz physics, paper-case1 sensors and disturbance, no I/O; "
          f"{'C RK4 step' if sim.body.use_c else 'Python step: the C step is not built'})")
    print(f"physics steps/s, Python step only: {python_only:.0f}  (ratio {core / python_only:.2f})")
    print(f"physics steps/s with MAVLink encoding: {coded:.0f}")

    # the plant as its own process, in lockstep against a stand-in fc over UDP
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadsitl.tools.cli", "plant", "--scenario", "paper-case1", "--link", "udpin:127.0.0.1:0",
         "--seed", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    try:
        line = proc.stdout.readline()
        port = int(line.split("udpin:127.0.0.1:")[1].split()[0])
        fc = StandInFc(port)
        fc.hello()
        t0 = time.perf_counter()
        answered = fc.fly(frames, [hover] * 4)
        wall = time.perf_counter() - t0
        rss = _peak_rss_mb(proc.pid)
        fc.close()
    finally:
        proc.terminate()
        proc.wait(10)
    sim_s = answered / 250.0
    print(f"lockstep frames/s with a pymavlink stand-in fc over UDP: {answered / wall:.0f} "
          f"(real-time factor {sim_s / wall:.1f}x; the stand-in's blocking select sets the pace)")
    print(f"plant peak resident memory: {rss:.1f} MB")


def bench_fly(runs: int, busy: int = 0) -> None:
    """The lockstep paper-case1 flight as `quadsitl fly` runs it (two processes over UDP, recording).

    This machine is shared and noisy: the flight is flown `runs` times and the median is the figure. With
    `busy` N, each round flies it three ways, one after the other: idle, with both parts on one core (the
    ceiling of sharing: a busy machine confines them to one), and beside N busy processes (a spinning
    Python loop each, as a user's other programs would be). Interleaved, the three see the machine in the
    same minutes (its speed drifts by a factor of two within minutes), and the ratios compare like with like.
    """
    import statistics

    idle, one, loaded = Flights("idle"), Flights("one core"), Flights(f"{busy} busy")
    for i in range(max(1, runs)):
        idle.fly(i)
        if busy <= 0:
            continue
        with _one_core() as confined:
            if confined:
                one.fly(i)
        with _busy_processes(busy):
            loaded.fly(i)
    w = idle.wall
    loop = w.get("loop", {})
    a = statistics.median(idle.factors)
    print(f"real-time factor: {a:.1f}x  (median of {len(idle.factors)}; 250 Hz control, "
          "1 kHz physics, plant and fc over UDP)")
    print(f"fc compute per tick: p50 {loop.get('compute_p50_us', float('nan')):.0f} us, p99 {loop.get('compute_p99_us', float('nan')):.0f} us")
    print(f"peak resident memory: plant {w['peak_rss_mb']['plant']:.1f} MB, fc {w['peak_rss_mb']['fc']:.1f} MB")
    print(f"after landing: flight.mcap from the captures in {statistics.median(idle.mcap_s):.2f} s, flight.tlog and "
          f"sim.tlog in {statistics.median(idle.tlog_s):.2f} s (medians; the flight itself "
          f"{statistics.median(idle.flight_s):.2f} s)")
    if busy <= 0:
        return
    if one.factors:
        c = statistics.median(one.factors)
        print(f"both parts on one core, the machine otherwise idle: {c:.1f}x ({100.0 * c / a:.0f}% of idle): the most that "
              "sharing can give (a busy machine confines both parts to one core: tools/cores.py)")
    b = statistics.median(loaded.factors)
    print(f"real-time factor with {busy} busy process{'es' if busy > 1 else ''}: {b:.1f}x  (idle {a:.1f}x in this "
          f"run: {100.0 * b / a:.0f}% of it; {os.cpu_count()} cores"
          + (f"; {100.0 * b / statistics.median(one.factors):.0f}% of the one-core figure)" if one.factors else ")"))
    share = loaded.wall.get("core_sharing")
    if share:
        print(f"  core sharing (tools/cores.py), last busy run: plant and fc shared one core for {share['confined_s']:.2f} s "
              f"(start-up and stop included), {share['switches']} placement change(s)")


def bench_fly_in_process(runs: int) -> None:
    """`fly --in-process` (captures written, as a user runs it) and a sweep point (nothing written), each
    `runs` times; the median wall time per 4 ms frame, first frame to landing. Then the sweep point again
    on the Python reference (common/native.py python_only: every optional C piece off), in the same run."""
    import statistics
    import tempfile

    from quadsitl.common.native import python_only
    from quadsitl.tools.fly import flight_metrics, fly

    def python_reference(tmp: str) -> dict:
        with python_only():
            return flight_metrics("paper-case1", [], 0)[0]

    medians = {}
    for label, once in (
        ("fly --in-process (captures written)", lambda tmp: fly("paper-case1", tmp, seed=0, figures=False, mcap=False,
                                                                 echo=lambda *_: None, in_process=True).metrics),
        ("a sweep point (nothing written)", lambda tmp: flight_metrics("paper-case1", [], 0)[0]),
        ("a sweep point on the Python reference, C pieces off", python_reference),
    ):
        per_frame, factors = [], []
        for _ in range(max(1, runs)):
            with tempfile.TemporaryDirectory() as tmp:
                w = once(tmp)["wall"]
            frames = w["flight_sim_seconds"] * 250.0  # LOOP_RATE: one frame per tick
            per_frame.append(w["seconds"] / frames * 1e6)
            factors.append(w["real_time_factor"])
        medians[label] = statistics.median(per_frame)
        print(f"in-process flight per frame: {medians[label]:.0f} us "
              f"({label}; {statistics.median(factors):.1f}x real time; median of {len(per_frame)})")
    point, reference = medians["a sweep point (nothing written)"], medians[
        "a sweep point on the Python reference, C pieces off"]
    print(f"C pieces / Python reference, same run: {point / reference:.2f} of the time per frame")


@contextlib.contextmanager
def _one_core():
    """This process, and so the parts it starts, on one core for the block: what the parts cost each other
    there (a context switch and a socket round trip each way per frame, and each other's off-the-critical-path
    work, which two cores overlap). Yields False (and changes nothing) where affinity cannot be set."""
    try:
        allowed = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        yield False
        return
    if len(allowed) < 2:
        yield False
        return
    try:
        os.sched_setaffinity(0, {max(allowed)})
    except OSError:
        yield False
        return
    try:
        yield True
    finally:
        os.sched_setaffinity(0, allowed)


@contextlib.contextmanager
def _busy_processes(n: int):
    """`n` busy processes (a spinning Python loop each) for the block, killed after it."""
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(0.5)  # running, and seen as load by the parts' supervisor
        yield hogs
    finally:
        for h in hogs:
            h.kill()
            h.wait()


@dataclass
class Flights:
    """paper-case1 flights flown one by one (`fly`): per flight its real-time factor, the seconds spent writing
    flight.mcap and the tlogs after landing, and the flight's own wall time; `wall`: the last one's account."""

    label: str
    factors: list[float] = field(default_factory=list)
    mcap_s: list[float] = field(default_factory=list)
    tlog_s: list[float] = field(default_factory=list)
    flight_s: list[float] = field(default_factory=list)
    wall: dict = field(default_factory=dict)

    def fly(self, i: int) -> None:
        import tempfile

        from quadsitl.tools.fly import fly

        with tempfile.TemporaryDirectory() as tmp:
            run = fly("paper-case1", tmp, seed=0, figures=False, echo=lambda *_: None)
        w = self.wall = run.metrics["wall"]
        self.factors.append(w["real_time_factor"])
        self.mcap_s.append(w["mcap_seconds"])
        self.tlog_s.append(w["tlog_seconds"])
        self.flight_s.append(w["seconds"])
        print(f"run {i + 1} ({self.label}): {w['flight_sim_seconds']:.1f} s simulated in {w['seconds']:.2f} s of wall "
              f"time (first frame to landing): {w['real_time_factor']:.1f}x", flush=True)


def bench_sweep(workers: int = 2) -> None:
    """Sweep throughput on a fixed grid (8 points of a 26 s flight) with 2 workers, in-process then process
    isolation in the same run; cluster start-up included, as a user waits for it.

    dask and distributed are imported before either mode is timed: a `quadsitl sweep` pays that once in
    either mode, and inside the timing only the first mode measured would (its time is printed apart)."""
    import tempfile

    start = time.monotonic()
    import dask  # noqa: F401
    import distributed  # noqa: F401

    print(f"(imports of dask and distributed, before either mode is timed: {time.monotonic() - start:.2f} s)")
    from quadsitl.tools.sweep import Axis, sweep

    short = ["flight.trajectory.type=cubic", "flight.trajectory.duration_s=15", "flight.trajectory.to_ned_m=[20, 5, 0]",
             "flight.takeoff_duration_s=3", "flight.hold_before_s=1", "flight.hold_after_s=1", "flight.land_duration_s=3"]
    axes = [Axis.parse("smc.rho=0.8,1.2"), Axis.parse("plant.timing.loop_jitter=0,0.1,0.2,0.3")]
    rates = {}
    for isolation in ("in-process", "process"):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.monotonic()
            result = sweep("paper-case1", axes, workers=workers, out=tmp, extra=short, isolation=isolation)
            wall = time.monotonic() - start
        sim = sum(float(r["sim_seconds"]) for r in result.rows if r.get("sim_seconds"))
        rates[isolation] = sim / wall
        print(f"sweep throughput: {rates[isolation]:.1f} simulated s per wall s ({isolation}, {workers} workers: "
              f"{len(result.rows)} flights, {sim:.0f} simulated s in {wall:.1f} s of wall time, cluster start included)")
    print(f"in-process / process isolation: {rates['in-process'] / rates['process']:.2f}x")


def bench_sweep_memory(points: int, workers: int = 2) -> None:
    """A sweep of `points` short in-process flights: the client's resident memory as rows come in, to show
    it stays flat (rows streamed to CSV, results released, a bounded window of points submitted)."""
    import tempfile

    from quadsitl.tools.sweep import Axis, sweep

    tiny = ["flight.trajectory.type=cubic", "flight.trajectory.duration_s=1", "flight.trajectory.to_ned_m=[0.5, 0, 0]",
            "flight.takeoff_duration_s=1", "flight.hold_before_s=0", "flight.hold_after_s=0", "flight.land_duration_s=1",
            "flight.arm_delay_s=0.2", "flight.altitude_m=1"]
    seen: dict[int, float] = {}
    marks = {max(1, points // 10), points // 2, points}

    def progress(done: int, total: int, failed: int, elapsed: float, running: int) -> None:
        if done in marks:
            seen[done] = _rss_mb()

    with tempfile.TemporaryDirectory() as tmp:
        start = time.monotonic()
        result = sweep("paper-case1", [Axis.parse(f"smc.rho=1.0:1.5:{points}")], workers=workers, out=tmp,
                       extra=tiny, progress=progress)
        wall = time.monotonic() - start
        ok = sum(r["status"] == "ok" for r in result.rows)
    print(f"sweep of {points} points ({ok} flown, {workers} workers, in-process): {wall:.1f} s, "
          f"{points / wall:.1f} points per wall s")
    print("client resident memory: " + ", ".join(f"{mb:.0f} MB after {n} rows" for n, mb in sorted(seen.items())))


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


FUZZ_TARGETS = (
    ("ground udp", ["ground", "--start", "--link", "udp"]),
    ("ground tcp", ["ground", "--start", "--link", "tcp"]),
    ("ground udp+tcp, only invalid", ["ground", "--start", "--link", "both", "--only-invalid"]),
    ("sim link -> fc", ["sim-fc", "--start", "--per-frame", "32"]),
    ("sim link -> plant", ["sim-plant", "--start", "--per-frame", "32"]),
)


def bench_fuzz(count: int) -> int:
    """`count` fuzzed packets on each link, each target started by the fuzzer (tools/fuzz.py --start): the
    ground link over UDP and over TCP (every kind of input), both with only invalid input (the hover must
    hold), and the sim link toward the fc and toward the plant. One line per target."""
    from quadsitl.tools import fuzz

    parser = argparse.ArgumentParser()
    fuzz.add_arguments(parser)
    failed = 0
    for name, argv in FUZZ_TARGETS:
        args = parser.parse_args([*argv, "--count", str(count), "--seconds", "3600", "--seed", "1"])
        try:
            r = fuzz.fuzz(args)
        except fuzz.FuzzError as exc:
            print(f"fuzz {name}: could not run: {exc}")
            failed += 1
            continue
        line = (f"fuzz {name}: {r.get('packets', 0)} packets in {r.get('seconds', 0.0):.1f} s = "
                f"{r.get('rate_pps', 0.0):.0f} packets/s; exits {r.get('exits')}; tracebacks {r.get('tracebacks')}")
        d = r.get("drift")
        if d:
            h, v = d.get("truth_max_horizontal_m", d["max_horizontal_m"]), d.get("truth_max_vertical_m", d["max_vertical_m"])
            source = "true (plant)" if "truth_max_horizontal_m" in d else "estimated"
            line += (f"; {source} drift {h:.3f} m horizontal, {v:.3f} m vertical; "
                     f"mode changed {'yes' if d['mode_changed'] else 'no'}, armed changed "
                     f"{'yes' if d['armed_changed'] else 'no'}, parameters changed {len(d['params_changed'])}")
            if args.only_invalid:
                held = (h < 0.5 and v < 0.5 and not d["mode_changed"]
                        and not d["armed_changed"] and not d["params_changed"])
                line += f" (held within 0.5 m, nothing changed: {'yes' if held else 'NO'})"
                failed += not held
        if "flight_finished" in r:
            line += f"; flight finished {'yes' if r['flight_finished'] else 'NO'} ({r.get('flight_done_line') or 'never done'})"
        if r.get("error"):
            line += f"; error: {r['error']}"
        print(line, flush=True)
        if r.get("interrupted"):
            return 130
        for t in r.get("traceback_texts", [])[:3]:
            print("    " + t.replace("\n", "\n    "), flush=True)
        failed += bool(r.get("exits") or r.get("tracebacks") or r.get("error"))
    return 1 if failed else 0


def main(args: argparse.Namespace) -> int:
    if args.what == "plant":
        bench_plant(args.seconds)
    elif args.what == "fly":
        if args.in_process:
            bench_fly_in_process(args.runs)
        else:
            bench_fly(args.runs, args.busy)
    elif args.what == "loop":
        from quadsitl.tools.benchloop import bench_loop

        return bench_loop()
    elif args.what == "sweep":
        if args.points:
            bench_sweep_memory(args.points)
        else:
            bench_sweep()
    elif args.what == "fuzz":
        return bench_fuzz(args.count)
    elif args.what == "moves":
        from quadsitl.tools.benchmoves import bench_moves

        bench_moves()
    return 0
