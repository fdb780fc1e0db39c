"""ROS 2 nodes: thin wrappers that translate messages and parameters to and from the core."""
