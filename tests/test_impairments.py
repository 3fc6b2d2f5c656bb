"""Link impairments: seeded loss, duplication and bounded reordering; the frame marker is never lost."""

import numpy as np

from quadsitl.plant.config import LinkImpairmentConfig
from quadsitl.plant.impairments import LinkImpairments


def run(cfg, n=20000, seed=1):
    imp = LinkImpairments(cfg, np.random.default_rng(seed))
    out = []
    for i in range(0, n, 4):
        batch = [i.to_bytes(4, "big"), (i + 1).to_bytes(4, "big"), (i + 2).to_bytes(4, "big"), b"M" + (i + 3).to_bytes(4, "big")]
        out.extend(imp.apply(batch, frozenset({3})))
    return imp, out


def test_off_by_default_is_identity():
    imp, out = run(LinkImpairmentConfig(), n=400)
    assert len(out) == 400 and not imp.active


def test_loss_and_duplication_rates():
    imp, out = run(LinkImpairmentConfig(loss_probability=0.1, duplicate_probability=0.05))
    markers = [p for p in out if p.startswith(b"M")]
    assert len(markers) == 5000  # protected: never lost
    assert 0.08 < imp.lost / 15000 < 0.12
    assert 0.035 < imp.duplicated / 15000 < 0.065
    assert len(out) == 20000 - imp.lost + imp.duplicated


def test_reordering_is_bounded_and_loses_nothing():
    cfg = LinkImpairmentConfig(reorder_probability=0.2, reorder_max_messages=3)
    imp, out = run(cfg)
    data = [p for p in out if not p.startswith(b"M")]
    idx = [int.from_bytes(p, "big") for p in data]
    assert imp.reordered > 2000
    assert len(set(idx)) == len(idx)
    # a packet comes after at most 3 later packets (counting markers, which are 1 in 4)
    position = {v: k for k, v in enumerate(int.from_bytes(p[-4:], "big") for p in out)}
    late = max(position[v] - v for v in idx)
    assert 1 <= late <= 3
    assert len(idx) >= 14990  # only the last few may still be held at the end


def test_same_seed_same_faults():
    cfg = LinkImpairmentConfig(loss_probability=0.1, reorder_probability=0.1)
    assert run(cfg, seed=7)[1] == run(cfg, seed=7)[1]
    assert run(cfg, seed=7)[1] != run(cfg, seed=8)[1]
