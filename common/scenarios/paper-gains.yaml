# Table I's own gains: k1 = k2 = k3 = 0.8, rho = 1.2. The sliding polynomial s^3 + 0.8 s^2 + 0.8 s + 0.8
# is not Hurwitz (roots 0.050 +/- 0.942j, -0.899): on s = 0 the error oscillates and grows. Flown anyway,
# with the warning, to show what the printed gains do.
name: paper-gains
description: "Paper Table I gains (k1 = k2 = k3 = 0.8, rho = 1.2): not Hurwitz; the error grows"
vehicle: paper-plus
plant:
  physics_rate_hz: 1000
  # frame_rate_hz follows fc.params.LOOP_RATE (default 250 Hz): one frame per control tick
  disturbances:
    - {type: paper_random, bound_L: 1.0, offset: 0.6, hold_s: 1.0, axes: xy}
fc:
  params:
    SMC_K1: 0.8
    EST_RATE_OBS: 1   # the controller's rates observed from the gyro and the commanded torque (fc/rate_observer.py)
    SMC_K2: 0.8
    SMC_K3: 0.8
    SMC_RHO: 1.2
flight:
  yaw_deg: 0.0   # the paper drives the yaw displacement to zero (Section IV-A)
