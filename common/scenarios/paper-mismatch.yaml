# The paper's Case I flown with a wrong model: the fc's model of the vehicle is 20 % heavier, has 30 %
# more inertia and 10 % less thrust per rotor speed than the vehicle it flies, whose motors are twice
# as slow as its file says (the fc models none). The paper's claim is robustness: rho > L should still track.
name: paper-mismatch
description: "Case I with the fc's model off: mass +20 %, inertia +30 %, thrust coefficient -10 %, motor lag x2"
vehicle: paper-plus
plant:
  physics_rate_hz: 1000
  vehicle_scale: {motor_time_constant_scale: 2.0}
  disturbances:
    - {type: paper_random, bound_L: 1.0, offset: 0.6, hold_s: 1.0, axes: xy}
fc:
  model: {mass_scale: 1.2, inertia_scale: 1.3, thrust_coefficient_scale: 0.9}
  params:
    SMC_RHO: 1.2
    EST_RATE_OBS: 1   # the controller's rates from the gyro and the commanded torque (fc/rate_observer.py; fc/estimator.py: 2.3 -> 0.7 cm)
flight:
  altitude_m: 5.0
  yaw_deg: 0.0
  trajectory: {type: paper}
