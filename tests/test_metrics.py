"""metrics.json's figures from known signals: the three tracking windows and the chattering figures."""

import math

import numpy as np
import pytest

from quadsitl.fc.core import INTERNAL_FIELDS
from quadsitl.plant.server import TRUTH_FIELDS
from quadsitl.tools.metrics import Series, compute_metrics

TRAJ_PHASE = 4.0  # fc.flight.PHASES.index("trajectory")


def flight(n=6000, dt_us=10_000):
    """60 s of trajectory at 100 Hz: the error is 0.10 m north for the first 10 s, 0.02 m east after."""
    t_us = np.arange(n, dtype=np.int64) * dt_us
    traj_t = t_us * 1e-6
    truth = np.zeros((n, len(TRUTH_FIELDS)))
    internals = np.zeros((n, len(INTERNAL_FIELDS)))
    col = {f: i for i, f in enumerate(TRUTH_FIELDS)}
    icol = {f: i for i, f in enumerate(INTERNAL_FIELDS)}
    truth[:, col["q_w"]] = 1.0
    early = traj_t < 10.0
    truth[early, col["p_n"]] = 0.10
    truth[~early, col["p_e"]] = 0.02
    internals[:, icol["phase"]] = TRAJ_PHASE
    internals[:, icol["traj_t"]] = traj_t
    # sw_x flips sign every sample (100 per s); sw_y every 10th (10 per s), with a zero that is not a flip
    internals[:, icol["sw_x"]] = np.where(np.arange(n) % 2 == 0, 1.2, -1.2)
    internals[:, icol["sw_y"]] = np.where((np.arange(n) // 10) % 2 == 0, 0.5, -0.5)
    internals[5, icol["sw_y"]] = 0.0
    # u0 ramps at 0.01 per s, u1 at -0.03 per s; u2, u3 constant: mean |du/dt| = 0.01
    internals[:, icol["u0"]] = 0.5 + 0.01 * traj_t
    internals[:, icol["u1"]] = 0.5 - 0.03 * traj_t
    internals[:, icol["u2"]] = internals[:, icol["u3"]] = 0.5
    return Series(t_us, TRUTH_FIELDS, truth), Series(t_us, INTERNAL_FIELDS, internals)


def test_three_windows_whole_transient_and_steady():
    m = compute_metrics(*flight(), None, 1.0, 1.2)
    tr = m["tracking"]
    assert tr["transient"]["peak_m"]["horizontal"] == pytest.approx(0.10)
    assert tr["transient"]["rms_m"]["x"] == pytest.approx(0.10) and tr["transient"]["to_trajectory_s"] < 10.0
    assert tr["steady"]["rms_m"]["horizontal"] == pytest.approx(0.02)
    assert tr["steady"]["from_trajectory_s"] == pytest.approx(10.0)
    whole = math.sqrt((1000 * 0.10**2 + 5000 * 0.02**2) / 6000)
    assert tr["whole"]["rms_m"]["horizontal"] == pytest.approx(whole)
    assert tr["whole"]["peak_m"]["horizontal"] == pytest.approx(0.10)
    # the headline keys stay the steady window's
    assert m["tracking_rms_m"]["horizontal"] == pytest.approx(0.02)
    assert m["tracking_max_m"]["horizontal"] == pytest.approx(0.02)


def test_chattering_counts_sign_changes_and_actuator_rates():
    ch = compute_metrics(*flight(), None, 1.0, 1.2)["chattering"]
    span = 59.99
    assert ch["switching_rate_hz"]["x"] == pytest.approx(5999 / span)
    assert ch["switching_rate_hz"]["y"] == pytest.approx(599 / span)  # the zero at sample 5 is skipped, not counted
    assert ch["actuator_activity_per_s"] == pytest.approx(0.01)


def test_no_trajectory_gives_nan_not_an_error():
    truth, internals = flight(100)
    internals.values[:, INTERNAL_FIELDS.index("phase")] = 0.0
    m = compute_metrics(truth, internals, None, 1.0, 1.2)
    assert m["tracking"]["whole"]["samples"] == 0 and math.isnan(m["tracking"]["whole"]["rms_m"]["horizontal"])
    assert math.isnan(m["chattering"]["switching_rate_hz"]["x"]) and math.isnan(m["chattering"]["actuator_activity_per_s"])


def test_an_in_memory_capture_gives_the_arrays_a_capture_file_gives(tmp_path):
    """FloatCapture (sweep points) against CaptureWriter + load_floats (`fly`): the same records give the
    same times and the same doubles, NaN, inf, signed zero, ints and numpy floats included; a record of
    the wrong length is refused by both, before anything of it is kept."""
    from quadsitl.common.capture import CaptureWriter, FloatCapture
    from quadsitl.tools.metrics import load_floats, memory_floats

    fields = ("a", "b", "c")
    rng = np.random.default_rng(3)
    records = [(i * 4000 + int(rng.integers(0, 3)), tuple(float(v) for v in rng.normal(size=3) * 10.0 ** rng.integers(-300, 300, 3)))
               for i in range(500)]
    records += [(2_000_000, (math.nan, math.inf, -0.0)), (2_004_000, (-math.inf, 5, np.float64(1e-310))),
                (2**53 + 1, (True, 1e308, -1e-320)),  # a time a double would round
                (5.7, (1.0, 2.0, 3.0)), (2**64, (1.0, 2.0, 3.0)), (-2**70, (1.0, 2.0, 3.0)),  # a runaway clock:
                (True, (1.0, 2.0, 3.0)), (np.int64(7), (1.0, 2.0, 3.0))]                   # clamped, as a file's
    refused = [(9_000_000, (1.0, 2.0)), (math.nan, (1.0, 2.0, 3.0)), (math.inf, (1.0, 2.0, 3.0)),
               (9_000_000, (1.0, None, 3.0))]
    writer, memory = CaptureWriter(tmp_path / "c.qscap"), FloatCapture()
    errors = {}
    for cap in (writer, memory):
        cid = cap.channel("x/floats", "floats", fields)
        for t_us, values in records:
            cap.floats(cid, t_us, values)
        for t_us, values in refused:
            try:
                cap.floats(cid, t_us, values)
            except Exception as exc:
                errors.setdefault(type(cap).__name__, []).append(type(exc).__name__)
    writer.close()
    assert errors["FloatCapture"] == errors["CaptureWriter"] and len(errors["FloatCapture"]) == len(refused)
    file, mem = load_floats(tmp_path / "c.qscap", "x/floats"), memory_floats(memory, "x/floats")
    assert mem.fields == file.fields == fields
    assert mem.t_us.dtype == file.t_us.dtype == np.int64 and np.array_equal(mem.t_us, file.t_us)
    assert mem.values.shape == file.values.shape == (len(records), 3)
    assert mem.values.tobytes() == file.values.tobytes()  # bit for bit, NaN and -0.0 too
    assert list(mem.t_us)[:-6] == [t for t, _ in records][:-6]
    assert list(mem.t_us)[-6:] == [2**53 + 1, 5, 2**63 - 1, -2**63, 1, 7]
    memory.floats(cid, 9_000_000, (1.0, 2.0, 3.0))  # the arrays handed out are copies: the capture goes on
    assert len(memory_floats(memory, "x/floats").t_us) == len(records) + 1 and len(mem.t_us) == len(records)
    empty = memory_floats(memory, "never/declared")
    assert empty.values.shape[0] == 0 and len(empty.t_us) == 0
