# The paper's Case I (Section V-A): rho > L, the vehicle tracks r(t) with bounded error.
name: paper-case1
description: "Paper Case I: sliding-mode x/y tracking of r(t) = a t^2 - b t^3 with rho = 1.2 > L = 1.0"
vehicle: paper-plus
plant:
  physics_rate_hz: 1000
  # frame_rate_hz follows fc.params.LOOP_RATE (default 250 Hz): one frame per control tick
  # sensors: the default `paper-mocap` suite (plant/sensors.py)
  disturbances:
    # Fig. 3: "random signal with a flat": offset 0.6 plus a random part in [-0.4, 0.4] held 1 s,
    # so |gamma| <= L = 1.0 m/s^4, at the input of the x and y four-integrator chains (eq. 26).
    - {type: paper_random, bound_L: 1.0, offset: 0.6, hold_s: 1.0, axes: xy}
fc:
  params:
    SMC_RHO: 1.2   # Table I; the sliding gains k1..k3 are the Hurwitz defaults (poles -1, -1.5, -2)
    EST_RATE_OBS: 1   # the controller's rates observed from the gyro and the commanded torque (fc/rate_observer.py)
flight:
  altitude_m: 5.0
  yaw_deg: 0.0   # the paper drives the yaw displacement to zero (Section IV-A)
  trajectory: {type: paper}   # r(t) = 0.208 t^2 - 0.00231 t^3 on x, y held (Fig. 4)
