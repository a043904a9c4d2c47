"""Test isolation every package's suite shares.

`colcon test` runs the packages' suites in parallel, and their nodes use the same topic names
(/camera/color/image_raw, /joint_states, ...): on one ROS domain one suite's messages reach
another's subscribers. Each suite's conftest.py calls :func:`own_domain` first.
"""
import os

DOMAINS = {'taksie_common': 11, 'taksie_sim_bridge': 12, 'taksie_demos': 13, 'taksie_learning': 14,
           'taksie_evaluator': 15, 'taksie_generator': 16, 'taksie_policy': 17, 'taksie_bringup': 18, 'taksie_ros': 19}


def own_domain(package: str) -> int:
    """Put this process (and the processes it starts) on ``package``'s own ROS domain."""
    domain = DOMAINS[package]
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    return domain
