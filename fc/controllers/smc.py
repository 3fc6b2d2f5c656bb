"""`smc`: the paper's controller (fc/controller.py PaperController) behind the controller interface.

Its parameters are fc/params.py's SMC_*, ALT_*, YAW_*, TILT_MAX, ANG_ACC_MAX; its gain check is the
sliding polynomial's Routh-Hurwitz test (fc/gains.py).
"""

from __future__ import annotations

from quadsitl.fc.controller import ControlOutput, PaperController
from quadsitl.fc.controllers.interface import ControllerModel, FlatReference
from quadsitl.fc.estimator import Estimate
from quadsitl.fc.gains import GainCheck, check_sliding_gains


class SmcController:
    PARAMS = ()  # declared in fc/params.py with the fc's own

    def __init__(self, model: ControllerModel, params) -> None:
        self.params = params
        self.law = PaperController(model.mass_kg, list(model.inertia_kgm2), params.controller_gains())

    def set_params(self, params) -> None:
        self.law.set_gains(params.controller_gains())

    def gain_check(self) -> GainCheck:
        g = self.law.gains
        return check_sliding_gains(g.k1, g.k2, g.k3)

    def update(self, estimate: Estimate, reference: FlatReference, dt_s: float) -> ControlOutput:
        # a FlatReference has Reference's fields (pos .. snap) by the same names: passed as it is
        return self.law.update(estimate, reference, reference.yaw_rad, reference.yaw_rate_rad_s)
