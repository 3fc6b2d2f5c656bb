# The paper's Case I flown with a wrong model: the fc's model of the vehicle is 20 % heavier, has 30 %
# more inertia and 10 % less thrust per rotor speed than the vehicle it flies, whose motors are twice
# as slow as its file says (the fc models none). The fc learns the thrust the vehicle makes in flight, as
# PX4 does (MPC_USE_HTE); the paper's law alone (--set fc.params.MPC_USE_HTE=0) settles 0.6 m above its
# reference with 7.9 cm of horizontal error: its robustness is to the disturbance, not to a wrong model.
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
    MPC_USE_HTE: 1   # the thrust learnt in flight (fc/thrust_effectiveness.py)
    EST_RATE_OBS: 1   # the controller's rates observed from the gyro and the commanded torque (fc/rate_observer.py)
flight:
  altitude_m: 5.0
  yaw_deg: 0.0
  trajectory: {type: paper}
