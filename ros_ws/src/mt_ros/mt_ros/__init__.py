"""ROS 2 plumbing shared by every node: topic names and QoS, parameter declaration, spinning,
diagnostics, and the in-process topics that link composed nodes without DDS."""
