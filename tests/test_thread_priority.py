"""lerobot_pad.thread_priority: the calling thread's scheduling policy survives code that changes it."""

from __future__ import annotations

import os
import sys

import pytest

from lerobot_pad.thread_priority import scheduling_policy_kept

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="SCHED_BATCH is Linux's")


def _policy() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


def test_a_policy_changed_in_the_block_is_given_back():
    before = _policy()
    with scheduling_policy_kept():
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))  # allowed without privileges
        assert _policy() == (os.SCHED_BATCH, 0)
    assert _policy() == before


def test_real_time_priority_set_in_the_block_is_given_back():
    """What SVT-AV1 does to the thread that starts it, where it may."""
    before = _policy()
    with scheduling_policy_kept():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except PermissionError:
            pytest.skip("real-time scheduling needs privileges this process lacks")
    assert _policy() == before


def test_the_policy_comes_back_when_the_block_raises():
    before = _policy()
    with pytest.raises(ValueError), scheduling_policy_kept():
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        raise ValueError("the block failed")
    assert _policy() == before
