"""vtube_planning: tubes and exit areas planned from occupancy maps (numpy, scipy, Pillow for map
images; no ROS, no bag or figure libraries, so the tube server installs without them)."""
