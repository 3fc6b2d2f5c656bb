# PX4's SIH quad-x (PX4 "Simulation In Hardware", vehicle type 0 = Quadcopter), so that the fc's model
# can match a plant flying SIH's airframe (`quadsitl fc --vehicle px4-sih-quadx`), or our plant can
# fly it (top-level `vehicle: px4-sih-quadx`).
#
# What was checked, in PX4/PX4-Autopilot:
# - SIH's defaults (src/modules/simulation/simulator_sih/sih_params.yaml): SIH_MASS 1.0 kg,
#   SIH_IXX 0.025, SIH_IYY 0.025, SIH_IZZ 0.03 kg m^2 (products 0), SIH_T_MAX 5.0 N and SIH_Q_MAX
#   0.1 N m per propeller, SIH_T_TAU 0.05 s, SIH_KDV 1.0 N/(m/s), SIH_KDW 0.025 N m/(rad/s).
# - SIH's quadcopter forces (src/modules/simulation/simulator_sih/sih.cpp,
#   generate_force_and_torques): with u0..u3 the motor outputs,
#     thrust  = -T_MAX (u0 + u1 + u2 + u3)               along body z (FRD)
#     roll    = L_ROLL T_MAX (-u0 + u1 + u2 - u3)         => motors 0, 3 right (+y), 1, 2 left
#     pitch   = L_PITCH T_MAX (+u0 - u1 + u2 - u3)        => motors 0, 2 front (+x), 1, 3 rear
#     yaw     = Q_MAX (+u0 + u1 - u2 - u3)                => motors 0, 1 push the body +z (FRD): CCW
#                                                            rotors (our spin convention), 2, 3 CW
# - PX4's quad-x geometry (src/lib/mixer/MultirotorMixer/geometries/quad_x.toml): front_right CCW,
#   rear_left CCW, front_left CW, rear_right CW, at 45 deg; and the SIH airframe
#   (ROMFS/px4fmu_common/init.d-posix/airframes/10040_sihsim_quadx): CA_ROTOR0 (+1, +1),
#   CA_ROTOR1 (-1, -1), CA_ROTOR2 (+1, -1) KM -0.05, CA_ROTOR3 (-1, +1) KM -0.05, where a positive
#   CA_ROTORn_KM means CCW (src/modules/control_allocator/module.yaml). All three agree with the
#   order and spins below.
# The rotor constants are SIH's per-propeller maxima in our rotor-speed form:
#   thrust_coefficient 5e-6 x (1000 rad/s)^2 = 5.0 N = SIH_T_MAX; torque_coefficient 1e-7 x 1000^2 =
#   0.1 N m = SIH_Q_MAX (SIH has no rotor speed; 1000 rad/s is only the scale that makes these match).
#
# Where this differs from SIH (so the fc's model is close, not exact, on a real SIH plant):
# - Arm: 0.17 m at 45 deg (x = y = 0.1202 m) as issue 10 gives it. SIH's own defaults put the motors
#   at SIH_L_ROLL = SIH_L_PITCH = 0.2 m ("half the distance between the left and right motors"),
#   i.e. x = y = 0.2 m, an arm of 0.283 m: its roll and pitch authority is 1.66 times this model's.
# - Thrust law: SIH's quad thrust is linear in the output (T_MAX u); ours is quadratic in the
#   rotor-speed fraction (k (u w_max)^2). Both give 5 N at u = 1; at hover SIH needs u = 0.49, this
#   model u = 0.70.
# - SIH's angular damper SIH_KDW (0.025 N m/(rad/s)) has no field here; its linear drag SIH_KDV is
#   linear_drag_n_per_m_s below (SIH applies it to the air-relative velocity, as our plant does).
name: px4-sih-quadx
mass_kg: 1.0                                 # kg, SIH_MASS
inertia_kgm2: [0.025, 0.025, 0.03]           # kg m^2, SIH_IXX, SIH_IYY, SIH_IZZ
rotors:                                      # PX4 quad-x order (motor 1..4 = SIH u0..u3), body FRD
  - {position_frd_m: [0.1202, 0.1202, 0.0], spin: ccw}     # motor 1, front right
  - {position_frd_m: [-0.1202, -0.1202, 0.0], spin: ccw}   # motor 2, rear left
  - {position_frd_m: [0.1202, -0.1202, 0.0], spin: cw}     # motor 3, front left
  - {position_frd_m: [-0.1202, 0.1202, 0.0], spin: cw}     # motor 4, rear right
thrust_coefficient_n_per_rad2_s2: 5.0e-6     # N/(rad/s)^2: 5 N at 1000 rad/s = SIH_T_MAX
torque_coefficient_nm_per_rad2_s2: 1.0e-7    # N m/(rad/s)^2: 0.1 N m at 1000 rad/s = SIH_Q_MAX
max_rotor_speed_rad_s: 1000.0                # rad/s, the scale of the two coefficients above
motor_time_constant_up_s: 0.05               # s, SIH_T_TAU (one first-order lag both ways)
motor_time_constant_down_s: 0.05             # s, SIH_T_TAU
linear_drag_n_per_m_s: 1.0                   # N/(m/s), SIH_KDV
