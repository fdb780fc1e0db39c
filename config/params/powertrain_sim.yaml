# powertrain_sim: every parameter at its default (ros2 run dmf_cpva_ros powertrain_sim --help).
# Use: powertrain_sim --ros-args --params-file config/params/powertrain_sim.yaml
/**:
  ros__parameters:
    # chain YAML file: a path, or a name in the package's config directory (idle_dmf.yaml, calibrated/idle_dmf.yaml; empty: driving_bifilar.yaml)
    config: ''
    # speed profile: idle | runup | steady | command
    profile: runup
    # steady / commanded engine speed [rpm]; settable while running with profile command
    rpm: 2000.0
    # simulated time [s]; 0: the profile's own (endless for steady, command)
    duration: 0.0
    # real-time factor: 1 real time, 10 ten times faster, 0 as fast as possible
    rate: 1.0
    # samples per published batch (100 = 50 ms at 2 kHz)
    batch: 100
    # teeth of the primary-flywheel wheel (J8)
    teeth_primary: 133
    # teeth of the gearbox input-shaft wheel (J10)
    teeth_gearbox: 60
    # pickup counter clock [Hz] (0: exact edge times)
    clock_hz: 20000000.0
    # tooth spacing error, rms [rad]
    spacing_error_rms: 0.0
    # probability that a tooth edge is missed
    missing_probability: 0.0
    # also publish the raw tooth-edge times
    publish_edges: false
    # exit when the profile ends (false: stay up, idle)
    exit_at_end: true
    # start publishing once this many subscribers are matched on /dmf/speeds
    wait_for: 0
    # with publish_edges, also this many on each edge topic (an edges tracker: wait_for counts /dmf/speeds only)
    wait_for_edges: 0
    # how long to wait for them [s]; then exit with an error
    wait_timeout: 120.0
    # publish /clock, the simulated time, for nodes on use_sim_time (false: another node is the time source)
    clock: true
    # run the profile this many times back to back, time running on (0: forever)
    repeat: 1
