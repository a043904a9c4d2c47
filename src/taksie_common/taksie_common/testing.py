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


class SpinInThread:
    """Spin ``nodes`` in their own executor on a background thread, as if in their own process.

    A sim bridge that cannot keep real time steps 0.1 s of sim per wake-up; in one executor with
    the nodes under test it takes their turns, and a slow machine then tests the executor, not the
    nodes. ``stop()`` joins the thread and destroys the nodes.
    """

    def __init__(self, context, *nodes):
        import threading

        from rclpy.executors import SingleThreadedExecutor

        self.nodes = nodes
        self.executor = SingleThreadedExecutor(context=context)
        for n in nodes:
            self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.executor.shutdown()
        self.thread.join()
        for n in self.nodes:
            n.destroy_node()
