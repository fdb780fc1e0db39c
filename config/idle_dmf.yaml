# 10-DOF idle powertrain with a dual-mass flywheel (no absorber): the base of every chain.
# Layout and defaults: docs/model.md sections 4-6 (assumptions where the paper's Tables 1-2
# were lost; identified values in config/calibrated, docs/model.md section 9).  Units (see dmf_cpva_ros/config.py for every key's unit and range):
#   J kg*m^2, K N*m/rad, c N*m*s/rad, lengths m, masses kg, pressures Pa, torques N*m.
name: idle_dmf
description: 10-DOF idle chain (clutch open, neutral), DMF only
roles: {engine: primary, gearbox: input_shaft}
inertias:
  - {name: pulley, J: 0.006}
  - {name: crank_front, J: 0.001}
  - {name: cyl1, J: 0.003, c_abs: 0.05}
  - {name: cyl2, J: 0.003, c_abs: 0.05}
  - {name: cyl3, J: 0.003, c_abs: 0.05}
  - {name: cyl4, J: 0.003, c_abs: 0.05}
  - {name: crank_rear, J: 0.0015}
  - {name: primary, J: 0.12}
  - {name: secondary, J: 0.06}
  - {name: input_shaft, J: 0.02, c_abs: 0.002}
couplings:
  - {type: shaft, between: [pulley, crank_front], K: 1.5e5, c: 3.0}
  - {type: shaft, between: [crank_front, cyl1], K: 3.0e5, c: 6.0}
  - {type: shaft, between: [cyl1, cyl2], K: 3.0e5, c: 6.0}
  - {type: shaft, between: [cyl2, cyl3], K: 3.0e5, c: 6.0}
  - {type: shaft, between: [cyl3, cyl4], K: 3.0e5, c: 6.0}
  - {type: shaft, between: [cyl4, crank_rear], K: 3.0e5, c: 6.0}
  - {type: shaft, between: [crank_rear, primary], K: 8.0e5, c: 16.0}
  - type: dmf
    between: [primary, secondary]
    K1: 600.0            # arc springs, first stage
    K2: 0.0              # single stage
    K_centrifugal: 0.002 # speed-dependent stiffness K1 + K_centrifugal Omega^2 [N*m*s^2/rad^3]
    c: 0.5               # viscous part
    k_h: 200.0           # Bouc-Wen hysteretic stiffness at standstill
    mu_arc: 0.1          # arc spring on its guide: friction T_f = mu_arc m_arc r_arc^2 Omega^2
    m_arc: 0.6           # total arc-spring mass [kg]
    r_arc: 0.1           # arc-spring centre-line radius [m]
    A: 1.0
    b: 25.0
    g: 25.0
    n: 1.0
  - {type: shaft, between: [secondary, input_shaft], K: 8.0e3, c: 0.16}
engine:
  cylinders: [cyl1, cyl2, cyl3, cyl4]
  firing_order: [1, 3, 4, 2]
  strokes: 4
  bore: 0.075
  stroke: 0.0848
  conrod: 0.140
  compression_ratio: 10.0
  m_osc: 0.45
  friction: 0.0
  imep_min: 0.0
  imep_max: 2.5e6
  cycle:
    model: parametric
    p_intake: 0.3e5        # throttled at idle: manifold pressure ~0.3 bar
    kappa: 1.32
    combustion_start_deg: -10.0
    combustion_duration_deg: 60.0
    wiebe_a: 5.0
    wiebe_m: 2.0
    max_order: 12
governor: {inertia: primary, kp: 0.5, ki: 2.0, tau: 0.1}
loads: []
solver: {method: rk4, dt_max: 2.5e-4, stability_factor: 0.7, output_rate: 4000.0}
profiles:
  idle: {rpm: 750.0, wander_rpm: 20.0, wander_hz: 0.3, duration: 20.0}
  runup: {start_rpm: 1000.0, end_rpm: 3500.0, ramp_time: 17.0, settle: 1.0}
  steady: {rpm: 2000.0, duration: 3.0, settle: 2.0}
