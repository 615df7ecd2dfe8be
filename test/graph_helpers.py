"""Helpers for tests that build nodes by hand on an in-process executor."""
import time

from delaystab_ros.graph.runner import reserve_domain_id
import rclpy
from rclpy.context import Context


def spin_until(ex, cond, seconds):
    """Spin ``ex`` until ``cond()`` holds; fail the test at the deadline (no sleeps)."""
    deadline = time.monotonic() + seconds
    while not cond():
        assert time.monotonic() < deadline, 'condition not reached in time'
        ex.spin_once(timeout_sec=0.05)


def new_context(stack, domain_id=None):
    """Make a Context on a reserved domain id, shut down when ``stack`` closes."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=reserve_domain_id(stack) if domain_id is None
               else domain_id)
    stack.callback(rclpy.shutdown, context=ctx)
    return ctx
