# The test car's driving chain (the paper's section 6: a Dongfeng Fengguang SUV, four-cylinder
# engine, Aisin CVT in its forward position), DMF only: the idle chain plus a driveline whose
# parts are referred to the gearbox input shaft through the overall ratio i (CVT x final drive;
# a quantity referred to the input shaft is its value at the wheels / i^2).  The vehicle-test
# chains (config/calibrated/driving_*.yaml) are identified from this file; the paper's own
# simulated chain (its Fig. 5, 11 DOF) stays in driving_dmf.yaml and feeds the study.
# Structure, values and sources: docs/model.md section 4.
base: idle_dmf.yaml
name: car_driving_dmf
description: 13-DOF test-car chain (CVT forward, halfshafts, wheels, vehicle), DMF only
inertias+:
  - {name: gearbox, J: 0.04}       # CVT input side: forward clutch, planetary, primary pulley
  - {name: wheels, J: 0.017}       # two driven wheels + hubs + discs, 2.5 kg*m^2 / i^2 (i = 12)
  - {name: vehicle, J: 1.36}       # 1700 kg at r = 0.34 m: 196 kg*m^2 / i^2 (i = 12)
couplings+:
  - {type: shaft, between: [input_shaft, gearbox], K: 1.0e5, c: 2.0}   # shaft to the pulley
  - {type: shaft, between: [gearbox, wheels], K: 104.0, c: 0.2}        # halfshafts, 1.5e4 / i^2
  - {type: shaft, between: [wheels, vehicle], K: 400.0, c: 12.0}       # tyres: slip damping
governor: {inertia: primary, kp: 2.0, ki: 10.0, tau: 0.1}
loads:
  - {at: vehicle, T0: 40.0, c1: 0.0, c2: 0.0002}
engine:
  cycle: {p_intake: 1.0e5}   # part load while driving: manifold near ambient
