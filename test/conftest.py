"""Test session set-up: an isolated ROS domain with localhost-only discovery, chosen before
any test initialises rclpy, so runs never see each other or the network."""

import os

from vtube_bringup.environment import pick_domain_id

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
os.environ.setdefault("ROS_DOMAIN_ID", str(pick_domain_id()))
