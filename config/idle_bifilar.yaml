# idle chain with DMF + bifilar CPVA on the secondary flywheel.
base: idle_dmf.yaml
name: idle_bifilar
absorbers:
  - type: bifilar
    at: secondary
    R: 0.112             # rotation centre to suspension point [m]
    l: 0.028             # suspension point to pendulum centre of mass [m]; sqrt(R/l) = 2
    m: 1.2               # total mass of the four pendulums [kg]
    I: 4.5e-4            # their moment of inertia about their centres of mass [kg*m^2]
    Ca: 0.005            # swing damping [N*m*s/rad]
    plate_radius: 0.154  # R2 of the paper's design space [m]
    min_radius: 0.132    # R1 [m]
    target_order: 2.0
    tuning_tolerance: 0.15   # the vehicle tests identify the tested sample's l (docs/model.md sec. 9)
