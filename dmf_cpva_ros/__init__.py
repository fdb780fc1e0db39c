"""dmf_cpva_ros: DMF + bifilar CPVA powertrain model, measurement chain and ROS 2 node suite.

Pure numerics live in ``model``, ``measure``, ``tracking`` and ``bag`` and never import rclpy;
the ROS 2 nodes in ``nodes`` are thin wrappers around them.  SI units inside; rpm only at the
edges (CLI flags, YAML keys ending in ``_rpm``, printed tables).
"""
__version__ = '0.1.0'

import os as _os

# numba's compiled kernels go to the user's cache, never into the source tree or the install
# (a read-only share/ or a clean clone stays clean).  An explicit NUMBA_CACHE_DIR wins.
_os.environ.setdefault('NUMBA_CACHE_DIR', _os.path.join(
    _os.environ.get('XDG_CACHE_HOME') or _os.path.join(_os.path.expanduser('~'), '.cache'),
    'dmf_cpva_ros', 'numba'))
# The matrices here are tiny (at most ~30 x 30) and the parallel work runs in processes: one
# BLAS thread per process (OpenBLAS' idle worker threads spun 3 % of a run-up's CPU), where
# numpy is not imported yet.  An explicit setting wins.
_os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
