"""``obu zygote``: forked children behave as started ``obu`` processes; exits are reported; bad
requests are answered, not fatal; the zygote ends with its stdin."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.hil, pytest.mark.usefixtures("private_netns")]  # tests/conftest.py

ROOT = Path(__file__).resolve().parents[2]
LOG = ROOT / "tests" / "data" / "jam_profile.log"


class _Zygote:
    def __init__(self, tmp_path: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "obu", "--log-level", "WARNING", "zygote",
                                      "--parent-pid", str(os.getpid())], cwd=ROOT, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=(tmp_path / "zygote.log").open("wb"))
        self._buf = b""

    def send(self, line: bytes) -> None:
        self.proc.stdin.write(line + b"\n")
        self.proc.stdin.flush()

    def reply(self, timeout_s: float = 20.0) -> dict:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            assert left > 0, "no reply from the zygote"
            if select.select([self.proc.stdout], [], [], left)[0]:
                chunk = os.read(self.proc.stdout.fileno(), 65536)
                assert chunk, "the zygote closed its stdout"
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def close(self) -> int:
        self.proc.stdin.close()
        return self.proc.wait(timeout=10)


def test_forked_child_runs_like_the_command_line(tmp_path):
    direct = tmp_path / "direct.jsonl"
    subprocess.run([sys.executable, "-m", "obu", "--log-level", "WARNING", "replay", str(LOG),
                    "--events", str(direct)], cwd=ROOT, check=True, timeout=60)
    z = _Zygote(tmp_path)
    try:
        forked = tmp_path / "forked.jsonl"
        z.send(json.dumps({"tag": "a", "argv": ["--log-level", "WARNING", "replay", str(LOG), "--events",
                                                 str(forked)], "log": str(tmp_path / "a.log")}).encode())
        got = z.reply()
        assert got["tag"] == "a" and isinstance(got["pid"], int)
        assert z.reply() == {"exit": got["pid"], "code": 0}
        assert forked.read_bytes() == direct.read_bytes() and direct.stat().st_size > 0
        # a failing command: its exit code and its traceback-free error in its own log
        z.send(json.dumps({"tag": "b", "argv": ["replay", str(tmp_path / "missing.log")],
                           "log": str(tmp_path / "b.log")}).encode())
        pid_b = z.reply()["pid"]
        done = z.reply()
        assert done["exit"] == pid_b and done["code"] != 0
        assert "missing.log" in (tmp_path / "b.log").read_text()
    finally:
        assert z.close() == 0


def test_bad_requests_are_answered_and_kills_reported(tmp_path):
    z = _Zygote(tmp_path)
    try:
        for bad in (b"not json", b"{}", b'{"tag": "x", "argv": 5, "log": "/tmp/x"}'):
            z.send(bad)
            assert "error" in z.reply()
        # an OBU on a virtual bus with no frames runs until stopped: kill it, see the signal
        z.send(json.dumps({"tag": "k", "argv": ["run", "--can-interface", "virtual", "--can-channel",
                                                 f"zygote-test-{os.getpid()}", "--station-id", "1",
                                                 "--events", str(tmp_path / "k.jsonl")],
                           "log": str(tmp_path / "k.log")}).encode())
        pid = z.reply()["pid"]
        log_path = tmp_path / "k.log"
        deadline = time.monotonic() + 30.0  # until the child has started its OBU (however loaded the machine)
        while "OBU 1 on virtual" not in (log_path.read_text() if log_path.exists() else ""):
            assert time.monotonic() < deadline, "the forked OBU did not start within 30 s"
            time.sleep(0.05)
        assert Path(f"/proc/{pid}/comm").read_text().strip() == "obu"  # what ps and top show
        os.kill(pid, signal.SIGKILL)
        assert z.reply() == {"exit": pid, "code": -signal.SIGKILL}
        assert log_path.read_text().count("OBU 1 on virtual") == 1
    finally:
        assert z.close() == 0


def test_warm_requests_are_answered_and_the_zygote_forks_after_a_bad_one(tmp_path):
    """The run's config and trust anchors (``{"warm": ...}``): "ok" for the paper scenario's, the
    error for each broken one, and a fork still works afterwards."""
    from simbridge.cosim import full_obu_tree
    from simbridge.pki import build_pki
    from simbridge.scenario import load_scenario

    tree = full_obu_tree(load_scenario(ROOT / "config" / "scenarios" / "paper.toml"))
    pki = build_pki(7, b"\0" * 16, (), 0)
    anchors = {"root": pki.root.encoded.hex(), "aa": pki.aa.encoded.hex()}
    z = _Zygote(tmp_path)
    try:
        z.send(json.dumps({"warm": {"obu_tree": tree, **anchors}}).encode())
        assert z.reply() == {"warm": "ok"}
        broken = [5, {"obu_tree": 5}, {"obu_tree": {"detector": {"no_such_key": 1}}},
                  {"obu_tree": tree, "root": "zz", "aa": anchors["aa"]},
                  {"obu_tree": tree, "root": anchors["aa"], "aa": anchors["aa"]}]  # not self-signed
        for bad in broken:
            z.send(json.dumps({"warm": bad}).encode())
            rep = z.reply()
            assert set(rep) == {"warm"} and rep["warm"] != "ok", bad
        z.send(json.dumps({"tag": "after", "argv": ["--log-level", "WARNING", "replay", str(LOG), "--events",
                                                     str(tmp_path / "after.jsonl")],
                           "log": str(tmp_path / "after.log")}).encode())
        assert z.reply()["tag"] == "after"
        assert z.reply(60.0)["code"] == 0
    finally:
        assert z.close() == 0


def test_a_child_gets_the_key_of_its_request_and_the_zygote_holds_none(tmp_path, monkeypatch):
    monkeypatch.delenv("OBU_CONTROL_KEY", raising=False)
    z = _Zygote(tmp_path)
    try:
        environ = Path(f"/proc/{z.proc.pid}/environ").read_bytes().split(b"\0")
        assert not any(v.startswith(b"OBU_CONTROL_KEY=") for v in environ)
        argv = ["fleet", "--connect", "tcp/127.0.0.1:9", "--join-wait-s", "0.2"]
        for tag, key in (("with", f"host z1 {'ab' * 32}"), ("without", "")):
            req = {"tag": tag, "argv": argv, "log": str(tmp_path / f"{tag}.log"), "key": key}
            z.send(json.dumps(req).encode())
            pid = z.reply()["pid"]
            assert z.reply(60.0) == {"exit": pid, "code": 2}
        # with the key it went on to join (and found no run); without, it stopped for want of one
        assert "cannot join" in (tmp_path / "with.log").read_text()
        assert "no control key" in (tmp_path / "without.log").read_text()
    finally:
        assert z.close() == 0


def test_a_fork_given_up_that_comes_late_is_ended(tmp_path):
    """simbridge gives a fork up after its timeout and starts the host another way: the child the
    zygote forks later must not run beside it as a second process of the same host id."""
    import random

    from obu.io import control_key
    from simbridge.cosim.zygote_client import Zygote, ZygoteError

    key = tmp_path / "control.key"
    control_key.ensure_key(key)
    with (tmp_path / "zygote.log").open("ab") as log:
        z = Zygote(sys.executable, str(ROOT), dict(os.environ), log)
        try:
            argv = ["router", "--listen", f"tcp/127.0.0.1:{random.randint(30000, 39999)}", "--name", "late",
                    "--control-key", str(key)]  # runs until it is told to end
            with pytest.raises(ZygoteError, match="did not fork within"):
                z.fork(argv, tmp_path / "late.log", 0.0)
            deadline = time.monotonic() + 30
            while not z.exited and time.monotonic() < deadline:
                select.select([z.proc.stdout], [], [], 0.1)
                z.pump()
            assert len(z.exited) == 1, "the late child was not ended"
        finally:
            z.close()
