# Calibrated chain (dmf-cpva calibrate; docs/model.md section 9): 38 evaluations, rms 0.976 tolerances at the fit points
# fitted values: dmf_K1 = 127.676, dmf_K_centrifugal = 0.0370551, dmf_k_h = 341.097, dmf_c = 1.41397, bifilar_Ca = 0.0326796, simple_Ca = 0.00604686, simple_pin = 3.4993e-05, input_K = 10297.6, input_c = 19.5685, sim_gain = 0.684691, car_k_h = 1.9444, car_mu_arc = 0.178191, car_wrap_angle = 1.64554, car_bifilar_l = 0.0239774, study_input_K = 5736.97, study_input_c = 9.30158, study_bifilar_Ca = 0.0226279
name: study_idle_bifilar_calibrated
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
- type: shaft
  between: [pulley, crank_front]
  K: 1.5e5
  c: 3.0
- type: shaft
  between: [crank_front, cyl1]
  K: 3.0e5
  c: 6.0
- type: shaft
  between: [cyl1, cyl2]
  K: 3.0e5
  c: 6.0
- type: shaft
  between: [cyl2, cyl3]
  K: 3.0e5
  c: 6.0
- type: shaft
  between: [cyl3, cyl4]
  K: 3.0e5
  c: 6.0
- type: shaft
  between: [cyl4, crank_rear]
  K: 3.0e5
  c: 6.0
- type: shaft
  between: [crank_rear, primary]
  K: 8.0e5
  c: 16.0
- type: dmf
  between: [primary, secondary]
  K1: 127.676
  K2: 0.0
  K_centrifugal: 0.0370551
  c: 1.41397
  k_h: 341.097
  mu_arc: 0.0
  m_arc: 0.6
  r_arc: 0.1
  A: 1.0
  b: 25.0
  g: 25.0
  n: 1.0
- type: shaft
  between: [secondary, input_shaft]
  K: 5736.972569511838
  c: 9.301579248908178
engine:
  cylinders: [cyl1, cyl2, cyl3, cyl4]
  firing_order: [1, 3, 4, 2]
  strokes: 4
  bore: 0.075
  stroke: 0.0848
  conrod: 0.14
  compression_ratio: 10.0
  m_osc: 0.45
  friction: 0.0
  imep_min: 0.0
  imep_max: 2.5e6
  cycle: {model: parametric, p_intake: 0.3e5, kappa: 1.32, combustion_start_deg: -10.0,
    combustion_duration_deg: 60.0, wiebe_a: 5.0, wiebe_m: 2.0, max_order: 12}
  excitation_gain: 0.684691
governor: {inertia: primary, kp: 0.5, ki: 2.0, tau: 0.1}
loads: []
solver: {method: rk4, dt_max: 0.00025, stability_factor: 0.7, output_rate: 4000.0}
profiles:
  idle: {rpm: 750.0, wander_rpm: 20.0, wander_hz: 0.3, duration: 20.0}
  runup: {start_rpm: 1000.0, end_rpm: 3500.0, ramp_time: 17.0, settle: 1.0}
  steady: {rpm: 2000.0, duration: 3.0, settle: 2.0}
absorbers:
- {type: bifilar, at: secondary, R: 0.112, l: 0.028, m: 1.2, I: 0.00045, Ca: 0.022627923093294415,
  plate_radius: 0.154, min_radius: 0.132, target_order: 2.0, tuning_tolerance: 0.15}
