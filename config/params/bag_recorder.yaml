# bag_recorder: every parameter at its default (ros2 run dmf_cpva_ros bag_recorder --help).
# Use: bag_recorder --ros-args --params-file config/params/bag_recorder.yaml
/**:
  ros__parameters:
    # bag directory to create (must not exist)
    output: ''
    # topic names to record, picked up whenever their publishers appear
    topics: [dmf/speeds, dmf/true_accel, dmf/orders, /clock]
    # MCAP chunk compression: none | zstd | lz4
    compression: none
    # MCAP chunk size [bytes]; SIGKILL loses at most one chunk
    chunk_size: 786432
    # stop after this long [s, wall time]; 0: until stopped
    max_duration: 0.0
    # stop this long [s, wall time] after the last message (or after the first publisher appeared, if none came); 0: never
    exit_on_idle: 0.0
    # stop once every publisher is gone after the last message
    exit_at_end: false
    # KEY=VALUE pairs for metadata.yaml custom_data (as ros2 bag record --custom-data)
    custom_data: ['']
