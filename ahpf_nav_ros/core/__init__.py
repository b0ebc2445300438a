"""Numerical core of ahpf_nav_ros: plain numpy / scipy / osqp / shapely, no ROS imports."""
