"""dmf_cpva_ros: DMF + bifilar CPVA powertrain model, measurement chain and ROS 2 node suite.

Pure numerics live in ``model``, ``measure``, ``tracking`` and ``bag`` and never import rclpy;
the ROS 2 nodes in ``nodes`` are thin wrappers around them.  SI units inside; rpm only at the
edges (CLI flags, YAML keys ending in ``_rpm``, printed tables).
"""
__version__ = '0.1.0'
