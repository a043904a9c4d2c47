"""Shared test setup: this suite's own ROS domain (colcon runs the suites in parallel)."""
from taksie_common.testing import own_domain

own_domain('taksie_ros')
