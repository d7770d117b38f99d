"""The host's brief wait for the rest of a step's frames works for any descriptor number: a fleet
host with a few hundred stations has bus sockets above 1023, where ``select`` (python-can's
``recv``) raises and the wait silently never happened."""

from __future__ import annotations

import os
import resource
import select
import socket

import pytest

from obu.cosim.host import wait_readable


def test_wait_readable_on_a_descriptor_above_select_s_limit():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 2100:
        pytest.skip(f"RLIMIT_NOFILE hard limit {hard} < 2100")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, 2100), hard))
    a, b = socket.socketpair()
    fd = os.dup2(a.fileno(), 2000)
    try:
        with pytest.raises(ValueError):
            select.select([fd], [], [], 0)  # what python-can's recv does with such a socket
        assert wait_readable(fd, 0.0) is False
        b.send(b"x")
        assert wait_readable(fd, 1.0) is True
        assert wait_readable(a.fileno(), 0.0) is True  # the same socket under its first number
    finally:
        os.close(fd)
        a.close()
        b.close()
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
