"""Files in and out, one module a side: :mod:`.readers` (vehicle-test recordings in: ASAM
MDF 4 / 3, UFF 58 / 58b, told by their content), :mod:`.csv_files` (the project's edge and
speed CSVs, the track CSV and its plot), :mod:`.export` (tracking results out: CSV, UFF 58,
MDF4) and :mod:`.recording` (``dmf-cpva import`` and the recording side of ``dmf-cpva
track``); no rclpy.  The sensor chain they feed is :mod:`dmf_cpva_ros.measure`."""

# the file names of a bag given as a file (rosbag2's storages, and their zstd)
BAG_FILES = ('.mcap', '.db3', '.mcap.zstd', '.db3.zstd')
