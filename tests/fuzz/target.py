"""What the fuzz ring's target modules share: the ``Target`` record (one decoder, its typed errors,
seeds and check), the repository root, the text and scratch-file helpers of the text and file
decoders, and the seed material several modules build on (the jf1 messages, the DENM wire and its
frames, GN broadcasts of them). The table itself is tests/fuzz/targets.py.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from obu.core.config import ObuConfig
from obu.core.model import FrontType, JamFrontMessage

REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Target:
    name: str
    decode: Callable[[bytes], Any]
    errors: tuple[type[BaseException], ...]
    seeds: Callable[[], Sequence[bytes]]
    check: Callable[[bytes, Any], None] | None = None
    tokens: tuple[bytes, ...] = ()
    max_len: int = 4096


def _text(data: bytes) -> str:
    return data.decode("utf-8", "replace")


# ---------------------------------------------------------------------- shared seeds: jf1, DENM, GN
_MSGS = (JamFrontMessage(7, 1, FrontType.UPSTREAM, 0, 1234.5, 10.25),
         JamFrontMessage(8, 2**32 - 1, FrontType.DOWNSTREAM, 1, -3.0, 0.0),
         JamFrontMessage(2**32 - 1, 0, FrontType.DUMMY,
                         0, 1e9, 1e10))


@functools.cache
def _denm_wire() -> Any:
    from obu.wire.ivc import wire_of

    return wire_of(dataclasses.replace(ObuConfig(), wire="denm"))


@functools.cache
def _denm_frames() -> tuple[bytes, ...]:
    from obu.wire.ivc import OwnState

    w = _denm_wire()
    out = []
    for i, m in enumerate(_MSGS[:2]):
        msg = dataclasses.replace(m, x_m=1000.0 + 700.0 * i, seq=i + 3, t_s=20.0 + i)
        history = [(15_000, 800.0 + 700 * i, m.carriageway), (18_000, 900.0 + 700 * i, m.carriageway)]
        frame, _ = w.own_record(40 + i, msg, OwnState(msg.t_s, msg.x_m, 25.0, m.carriageway), history)
        out.append(frame)
    return tuple(out)


def _denm_broadcast_seeds() -> list[bytes]:
    from obu.wire import broadcast as bc
    from obu.wire import geonet as gn
    from obu.wire.ivc import OwnState

    w = _denm_wire()
    frames = _denm_frames()
    state = OwnState(30.0, 1500.0, 27.5, 0)
    seeds = [w.broadcast(5, state, w.block(frames[:n]), n) for n in range(len(frames) + 1)]
    summary = bc.encode_summary(bc.summary_of(list(frames), True))
    sender = gn.encode_frame(gn.sender_frame(w._lpv(6, OwnState(31.0, 2500.0, 0.0, 1)), summary))
    seeds.append(bc.join_frames([sender, *frames]))
    return seeds


# ---------------------------------------------------------------------- a file per input
@functools.cache
def _scratch() -> Path:
    import atexit
    import shutil
    import tempfile

    shm = Path("/dev/shm")  # a file per input: in memory where there is one
    path = Path(tempfile.mkdtemp(prefix="fuzz-config-", dir=shm if shm.is_dir() else None))
    atexit.register(shutil.rmtree, path, True)
    return path


def _read_file(data: bytes, name: str) -> Any:
    p = _scratch() / name
    p.write_bytes(data)
    return p
