"""simbridge.cosim.sched: the OBU hosts' scheduling policy, and its [cosim] setting."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from obu.core.config import ConfigError
from simbridge.cosim import sched
from simbridge.cosim.sched import set_host_sched
from simbridge.cosim.settings import CosimSettings


def test_the_setting_defaults_to_normal_and_refuses_other_words():
    assert CosimSettings.from_tree(None).host_sched == "batch"
    assert CosimSettings.from_tree({"host_sched": "normal"}).host_sched == "normal"
    with pytest.raises(ConfigError, match="host_sched"):
        CosimSettings.from_tree({"host_sched": "fifo"})


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policies")
def test_a_host_and_what_it_forks_get_the_policy():
    # a stand-in for the zygote: it forks one child after it was given the policy
    code = ("import os, sys, time; sys.stdin.readline(); pid = os.fork()\n"
            "if pid == 0: time.sleep(30); os._exit(0)\n"
            "print(pid, flush=True); time.sleep(30)")
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    child = None
    try:
        assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
        set_host_sched(proc.pid, "normal")
        assert os.sched_getscheduler(proc.pid) == os.SCHED_OTHER
        set_host_sched(proc.pid, "batch")
        assert os.sched_getscheduler(proc.pid) == os.SCHED_BATCH
        proc.stdin.write("fork\n")
        proc.stdin.flush()
        child = int(proc.stdout.readline())
        assert os.sched_getscheduler(child) == os.SCHED_BATCH
    finally:
        if child is not None:
            os.kill(child, 9)
        proc.kill()
        proc.wait()


def test_a_refused_policy_is_a_warning_not_an_error(caplog):
    sched._warned.clear()  # (warned once per process)
    set_host_sched(2**22 + 12345, "batch")  # no such process
    assert "SCHED_BATCH refused" in caplog.text
