"""vtube agent: the paper's distributed swarm controller and its per-agent rclpy node."""
