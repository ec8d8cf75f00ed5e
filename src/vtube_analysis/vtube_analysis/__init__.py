"""vtube_analysis: rosbag2 I/O, run metrics and reports. Needs no ROS installation."""
