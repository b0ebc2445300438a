"""The ROS test harness itself: closing it never pulls a node from under a callback."""

import threading
import time

from ros_testing import RosHarness, allocate_domain_id, wait_until


def test_close_waits_for_the_callbacks_still_running():
    import rclpy
    from std_msgs.msg import Int32

    harness = RosHarness(allocate_domain_id(), name='harness_probe')
    node = harness.add_node(rclpy.create_node('busy', context=harness.context))
    pub = node.create_publisher(Int32, 'busy_count', 10)
    lock = threading.Lock()
    record = {'started': 0, 'finished': 0, 'errors': []}

    def slow_tick():
        # long enough that a close almost always lands inside a callback
        with lock:
            record['started'] += 1
        time.sleep(0.05)
        try:
            pub.publish(Int32(data=record['started']))
        except Exception as exc:  # recorded: the assertion below reports it
            with lock:
                record['errors'].append(repr(exc))
        with lock:
            record['finished'] += 1

    node.create_timer(0.005, slow_tick)
    assert wait_until(lambda: record['finished'] >= 3)
    harness.close()
    with lock:
        assert record['errors'] == []
        assert record['finished'] == record['started']
