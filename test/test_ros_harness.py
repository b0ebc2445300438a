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


def test_the_guard_race_of_shutdown_is_told_apart_from_a_tests_error():
    # The race CI hit in test_ros_sim's teardown, made deterministic: a handler the
    # executor makes after shutdown has set its guard to None fails inside rclpy.
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from ros_testing import _shutdown_race

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=allocate_domain_id())
    try:
        node = rclpy.create_node('guard_race', context=context)
        timer = node.create_timer(10.0, lambda: None)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        executor.shutdown()
        task = executor._make_handler(timer, node, lambda entity: None)
        task()
        error = task.exception()
        assert isinstance(error, AttributeError)
        assert _shutdown_race(error)
        try:
            None.trigger()
        except AttributeError as own:
            assert not _shutdown_race(own)
        assert not _shutdown_race(ValueError('trigger'))
        node.destroy_node()
    finally:
        context.try_shutdown()
