"""The sliding-surface gain check (Routh-Hurwitz) and the default pole placement.

On s = 0 the tracking error obeys e''' + k3 e'' + k2 e' + k1 e = 0, so the gains are only good
if s^3 + k3 s^2 + k2 s + k1 is Hurwitz: k1, k2, k3 > 0 and k3 k2 > k1 (Routh-Hurwitz for a
cubic). Table I's k1 = k2 = k3 = 0.8 fails the last test (0.64 < 0.8): roots 0.050 +/- 0.942j and
-0.899, so motion on the surface diverges slowly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GainCheck:
    hurwitz: bool
    roots: tuple[complex, ...]
    reason: str
    polynomial: str

    @property
    def ok(self) -> bool:
        """The controller interface's name for the verdict (fc/controllers/interface.py GainVerdict)."""
        return self.hurwitz

    @property
    def warning(self) -> str:
        return f"gains not Hurwitz: {self.polynomial}"

    def describe(self) -> str:
        """One line naming the polynomial, its roots and the verdict."""
        roots = ", ".join(_fmt_root(r) for r in self.roots)
        verdict = "Hurwitz" if self.hurwitz else f"NOT Hurwitz ({self.reason})"
        return f"sliding polynomial {self.polynomial}: roots {roots}: {verdict}"


def _fmt_root(r: complex) -> str:
    if abs(r.imag) < 1e-9:
        return f"{r.real:.3f}"
    return f"{r.real:.3f}{'+' if r.imag >= 0 else '-'}{abs(r.imag):.3f}j"


def check_sliding_gains(k1: float, k2: float, k3: float) -> GainCheck:
    """Routh-Hurwitz test of s^3 + k3 s^2 + k2 s + k1, with the roots for the message."""
    roots = tuple(sorted(np.roots([1.0, k3, k2, k1]).tolist(), key=lambda z: (z.real, z.imag)))
    if min(k1, k2, k3) <= 0.0:
        reason = "every coefficient must be > 0"
        ok = False
    elif k3 * k2 <= k1:
        reason = f"k3*k2 = {k3 * k2:.3g} must exceed k1 = {k1:.3g}"
        ok = False
    else:
        reason = ""
        ok = True
    return GainCheck(ok, roots, reason, f"s^3 + {k3:g} s^2 + {k2:g} s + {k1:g}")


def pole_placement(poles: tuple[float, float, float]) -> tuple[float, float, float]:
    """(k1, k2, k3) placing the sliding-surface poles at the given negative real values."""
    c = np.poly(poles)  # [1, k3, k2, k1]
    return float(c[3]), float(c[2]), float(c[1])
