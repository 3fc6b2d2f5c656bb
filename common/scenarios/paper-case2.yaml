# The paper's Case II (Section V-B): rho < L with the same disturbance: tracking diverges (Fig. 7-8).
name: paper-case2
description: "Paper Case II: rho = 0.4 < L = 1.0; the biased disturbance (offset 0.6 > rho) wins and the error grows"
vehicle: paper-plus
plant:
  physics_rate_hz: 1000
  # frame_rate_hz follows fc.params.LOOP_RATE (default 250 Hz): one frame per control tick
  disturbances:
    - {type: paper_random, bound_L: 1.0, offset: 0.6, hold_s: 1.0, axes: xy}
fc:
  params:
    SMC_RHO: 0.4
    EST_RATE_OBS: 1   # the controller's rates observed from the gyro and the commanded torque (fc/rate_observer.py)
flight:
  yaw_deg: 0.0   # the paper drives the yaw displacement to zero (Section IV-A)
