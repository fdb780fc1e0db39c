# 11-DOF driving powertrain with a dual-mass flywheel: the idle chain plus the vehicle,
# referred to the gearbox input shaft, and a road load on it.
base: idle_dmf.yaml
name: driving_dmf
description: 11-DOF driving chain (gear engaged), DMF only
inertias+:
  - {name: vehicle, J: 1.0}
couplings+:
  - {type: shaft, between: [input_shaft, vehicle], K: 200.0, c: 2.0}
governor: {inertia: primary, kp: 2.0, ki: 10.0, tau: 0.1}
loads:
  - {at: vehicle, T0: 40.0, c1: 0.0, c2: 0.0002}
engine:
  cycle: {p_intake: 1.0e5}   # part load while driving: manifold near ambient
