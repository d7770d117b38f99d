"""Child processes of the tests: how one is stopped."""

from __future__ import annotations

import signal
import subprocess


def terminate(proc: subprocess.Popen[str], timeout_s: float = 30.0) -> str:
    """SIGTERM (an OBU's clean exit: its logs flushed), a kill after ``timeout_s``; its stderr."""
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err
