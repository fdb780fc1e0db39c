"""rosbag2-compatible bag directories (metadata.yaml v9 + MCAP, profile ros2), no rclpy.

``writer``: :class:`BagWriter` records raw CDR messages; ``reader``: iterate and decode;
``repair``: salvage every intact message of a damaged or unfinished bag into a valid one.
"""
