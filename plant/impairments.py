"""Seeded faults on plant -> fc packets: loss, duplication and bounded reordering.

Pure: `LinkImpairments.apply(packets, protected)` returns the packets to send now, in order. A
reordered packet is held back and released after up to `reorder_max_messages` later packets.
`protected` packets (the frame's clock and its marker) are never lost or held, so lockstep cannot stall on
a lost frame; they still release held packets behind them, so reordering crosses frames as it would.
"""

from __future__ import annotations

import numpy as np

from quadsitl.plant.config import LinkImpairmentConfig


class LinkImpairments:
    def __init__(self, cfg: LinkImpairmentConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.active = cfg.loss_probability > 0 or cfg.duplicate_probability > 0 or cfg.reorder_probability > 0
        self.held: list[list] = []  # [packets still to pass, packet]
        self.lost = 0
        self.duplicated = 0
        self.reordered = 0

    def apply(self, packets: list[bytes], protected: frozenset[int] = frozenset()) -> list[bytes]:
        """Packets to send now; indices in `protected` pass untouched."""
        if not self.active:
            return packets
        c = self.cfg
        out: list[bytes] = []
        for i, p in enumerate(packets):
            out.extend(self._tick())
            if i in protected:
                out.append(p)
                continue
            r = self.rng.random(3).tolist()
            if r[0] < c.loss_probability:
                self.lost += 1
                continue
            if r[2] < c.reorder_probability:
                self.reordered += 1
                self.held.append([int(self.rng.integers(1, c.reorder_max_messages + 1)), p])
            else:
                out.append(p)
            if r[1] < c.duplicate_probability:
                self.duplicated += 1
                out.append(p)
        return out

    def _tick(self) -> list[bytes]:
        """Count one packet going past every held one; release those whose wait is over."""
        if not self.held:
            return []
        ready = []
        keep = []
        for entry in self.held:
            entry[0] -= 1
            (ready if entry[0] <= 0 else keep).append(entry)
        self.held = keep
        return [e[1] for e in ready]
