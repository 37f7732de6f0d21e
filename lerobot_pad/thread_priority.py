"""The calling thread's CPU scheduling policy, kept across code that changes it.

SVT-AV1, the AV1 encoder LeRobot writes video datasets with, switches the thread that starts it to the
real-time policy SCHED_FIFO at priority 99 when it may (run as root, as in most containers), and leaves it
so. Every process that thread starts afterwards inherits the policy, and a busy real-time process is never
preempted by ordinary ones: on a small machine, a data worker spinning at priority 99 can starve the
others on its core for good.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def scheduling_policy_kept() -> Iterator[None]:
    """Runs the block, then gives the calling thread back the scheduling policy and priority it had before
    (a no-op where the platform has no `os.sched_getscheduler`). Only the calling thread: threads started
    in the block keep what they were given."""
    if not hasattr(os, "sched_getscheduler"):
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
            try:
                os.sched_setscheduler(0, policy, param)
            except OSError as err:  # e.g. back up to a real-time priority it had been given (chrt)
                warnings.warn(f"could not restore this thread's scheduling policy ({err}); it now runs at "
                              f"policy {os.sched_getscheduler(0)}, priority {os.sched_getparam(0).sched_priority}",
                              RuntimeWarning, stacklevel=3)
