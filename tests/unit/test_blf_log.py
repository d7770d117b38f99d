"""A damaged ``.blf`` (Vector's binary log, python-can's reader): the frames of every container
but the broken one are replayed, the broken block counted once.

The files are python-can's BLFWriter's with a chosen container size. The test finds the containers
by the BLF framing itself (each top-level object: "LOBJ", header size, header version, object
size, object type; 4-byte padding) and says from the sizes alone which frames a broken container
takes with it: a classic CAN frame is a 48-byte object (base header 16, v1 header 16, CAN_MESSAGE
16), so frame i is bytes [48 i, 48 i + 48) of the uncompressed stream that the writer cuts into
containers of ``size`` bytes."""

from __future__ import annotations

import itertools
import random
import struct
import tracemalloc
import zlib
from pathlib import Path

import can
import pytest

from obu.io.canlog import LogFrames

FRAME_OBJECT_BYTES = 48
LOG_CONTAINER = 10


def _write(path: Path, n: int, container_bytes: int, level: int = -1) -> Path:
    with can.BLFWriter(str(path), max_container_size=container_bytes, compression_level=level) as w:
        for i in range(n):
            w.on_message_received(can.Message(timestamp=1.0 + i * 0.01, arbitration_id=0x100 + i % 4,
                                              data=bytes([i % 256] * 8), is_extended_id=False))
    return path


def _containers(data: bytes) -> list[tuple[int, int]]:
    """(offset, object size) of each top-level container."""
    pos, out = struct.unpack_from("<L", data, 4)[0], []
    while pos + 16 <= len(data):
        sig, _hsize, _hver, size, kind = struct.unpack_from("<4sHHLL", data, pos)
        assert sig == b"LOBJ"
        if kind == LOG_CONTAINER:
            out.append((pos, size))
        pos += size + size % 4
    return out


def _ids(frames: list[can.Message]) -> list[int]:
    return [m.data[0] for m in frames]


def _lost(n: int, container_bytes: int, broken: int) -> set[int]:
    """The frames whose bytes lie in container ``broken`` (wholly or in part)."""
    lo, hi = broken * container_bytes, (broken + 1) * container_bytes
    return {i for i in range(n) if FRAME_OBJECT_BYTES * i < hi and FRAME_OBJECT_BYTES * (i + 1) > lo}


def _read(path: Path) -> tuple[list[can.Message], int]:
    frames = LogFrames(path)
    got = list(frames)
    return got, frames.bad_lines


@pytest.mark.parametrize("container_bytes", [480, 100])  # 10 frames each; frames across containers
def test_a_broken_container_costs_its_frames_only(tmp_path, container_bytes):
    n = 200
    good = _write(tmp_path / "good.blf", n, container_bytes)
    data = bytearray(good.read_bytes())
    boxes = _containers(bytes(data))
    assert len(boxes) == -(-n * FRAME_OBJECT_BYTES // container_bytes)
    at, size = boxes[3]
    data[at + 32:at + size] = b"\xff" * (size - 32)  # the compressed bytes after the container's header
    broken = tmp_path / "broken.blf"
    broken.write_bytes(bytes(data))
    got, bad = _read(broken)
    assert bad == 1
    want = [i for i in range(n) if i not in _lost(n, container_bytes, 3)]
    assert _ids(got) == want
    # the reader after the bad block was given the file's header: the same time base as python-can's
    # reader of the whole file gives
    whole = list(can.BLFReader(str(good)))
    assert [m.timestamp for m in got] == [whole[i].timestamp for i in want]


def test_a_container_header_that_is_none_is_skipped(tmp_path):
    n = 100
    data = bytearray(_write(tmp_path / "good.blf", n, 480).read_bytes())
    boxes = _containers(bytes(data))
    for k in (2, 5):
        at, _size = boxes[k]
        data[at:at + 4] = b"XXXX"  # its signature
    broken = tmp_path / "broken.blf"
    broken.write_bytes(bytes(data))
    got, bad = _read(broken)
    assert bad == 2
    assert _ids(got) == [i for i in range(n) if i // 10 not in (2, 5)]


def test_garbage_after_the_header_ends_the_replay_counted(tmp_path):
    data = _write(tmp_path / "good.blf", 20, 480).read_bytes()
    header_bytes = struct.unpack_from("<L", data, 4)[0]
    path = tmp_path / "garbage.blf"
    path.write_bytes(data[:header_bytes] + b"\x00noise" * 300)
    got, bad = _read(path)
    assert got == [] and bad == 1


def test_a_log_cut_short_keeps_its_frames_and_says_so(tmp_path):
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    at, size = _containers(data)[6]
    path = tmp_path / "cut.blf"
    path.write_bytes(data[:at + size // 2])
    got, bad = _read(path)
    # python-can reads what the half container's compressed bytes give: its first frames, whole
    assert _ids(got)[:60] == list(range(60)) and _ids(got)[60:] == list(range(60, len(got))) and len(got) < 70
    assert bad == 1  # the container cut short


def test_a_header_with_a_wrong_size_is_a_value_error(tmp_path):
    data = bytearray(_write(tmp_path / "good.blf", 10, 480).read_bytes())
    data[4:8] = struct.pack("<L", 10 ** 9)
    path = tmp_path / "bad_header.blf"
    path.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="not a readable CAN log"):
        list(LogFrames(path))


def _container(objects: bytes, *, compress: bool = True) -> bytes:
    """A top-level log container of ``objects`` (BLF framing: base header, method, size, data)."""
    body = zlib.compress(objects) if compress else objects
    payload = struct.pack("<H6xL4x", 2 if compress else 0, len(objects)) + body
    size = 16 + len(payload)
    return struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, LOG_CONTAINER) + payload + b"\x00" * (size % 4)


def _splice(tmp_path: Path, name: str, k: int, new: bytes) -> tuple[Path, int]:
    """A log of 100 frames in containers of 10 with container ``k`` replaced by ``new``."""
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    at, size = _containers(data)[k]
    path = tmp_path / name
    path.write_bytes(data[:at] + new + data[at + size + size % 4:])
    return path, 100


def test_an_object_of_size_zero_is_a_bad_block_not_an_endless_loop(tmp_path):
    # python-can's parser steps on by the object's size: 0 yields the same frame for ever (#1584)
    frame = struct.pack("<4sHHLL", b"LOBJ", 16, 1, 0, 1) + struct.pack("<LHHQ", 2, 0, 0, 0) \
        + struct.pack("<HBBL8s", 1, 0, 8, 0x123, bytes(8))
    path, n = _splice(tmp_path, "zero.blf", 4, _container(frame * 3))
    frames = LogFrames(path)
    got = list(itertools.islice(frames, 1000))
    assert frames.bad_lines == 1
    assert _ids(got) == [i for i in range(n) if i // 10 != 4]


def _bomb(mib: int) -> bytes:
    """A container that declares 4 kB and inflates to ``mib`` MiB of zeros (~1 kB per MiB here)."""
    z = zlib.compressobj()
    body = b"".join(z.compress(bytes(1 << 20)) for _ in range(mib)) + z.flush()
    payload = struct.pack("<H6xL4x", 2, 4096) + body
    size = 16 + len(payload)
    return struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, LOG_CONTAINER) + payload + bytes(size % 4)


def test_a_zlib_bomb_is_a_bad_block_read_in_bounded_memory(tmp_path):
    path, n = _splice(tmp_path, "bomb.blf", 2, _bomb(200))
    tracemalloc.start()
    try:
        frames = LogFrames(path)
        got = list(frames)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert frames.bad_lines == 1
    assert _ids(got) == [i for i in range(n) if i // 10 != 2]
    assert peak < 64 << 20  # python-can alone inflates all 200 MB


def _rewrite(data: bytes, k: int, objects: bytes) -> bytes:
    """``data`` with container ``k`` holding ``objects`` instead (compressed)."""
    at, size = _containers(data)[k]
    return data[:at] + _container(objects) + data[at + size + size % 4:]


def _inflated(data: bytes, k: int) -> bytes:
    at, size = _containers(data)[k]
    return zlib.decompress(data[at + 32:at + size])


def test_an_object_of_a_huge_size_costs_its_container_only(tmp_path):
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    objects = bytearray(_inflated(data, 3))
    objects[8:12] = struct.pack("<L", 0x7FFFFFFF)  # its first frame's size: python-can joins all that follows
    path = tmp_path / "huge.blf"
    path.write_bytes(_rewrite(data, 3, bytes(objects)))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if i // 10 != 3]


def test_an_object_of_a_header_version_python_can_skips_is_counted(tmp_path):
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    objects = bytearray(_inflated(data, 3))
    objects[6:8] = struct.pack("<H", 7)  # the first frame's header version
    path = tmp_path / "version.blf"
    path.write_bytes(_rewrite(data, 3, bytes(objects)))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if i != 30]


@pytest.mark.parametrize("level", [-1, 0])  # compressed, stored
def test_a_container_size_that_covers_the_next_one_is_a_bad_block_and_the_next_one_is_read(tmp_path, level):
    data = bytearray(_write(tmp_path / "good.blf", 100, 480, level).read_bytes())
    boxes = _containers(bytes(data))
    at = boxes[3][0]
    data[at + 8:at + 12] = struct.pack("<L", boxes[5][0] - at)  # container 3 now ends where 5 begins
    path = tmp_path / "wide.blf"
    path.write_bytes(bytes(data))
    got, bad = _read(path)
    assert bad == 1
    lost = set() if level else set(range(30, 40))  # zlib's stream of 3 is whole: its frames are kept
    assert _ids(got) == [i for i in range(100) if i not in lost]


def test_an_unknown_compression_method_is_a_bad_block(tmp_path):
    data = bytearray(_write(tmp_path / "good.blf", 100, 480).read_bytes())
    at = _containers(bytes(data))[3][0]
    data[at + 16:at + 18] = struct.pack("<H", 3)
    path = tmp_path / "method.blf"
    path.write_bytes(bytes(data))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if i // 10 != 3]


def test_a_short_file_header_keeps_the_checks(tmp_path):
    # python-can writes 144 bytes of header; its reader takes any size from 72 on
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    short = bytearray(data[:72])
    short[4:8] = struct.pack("<L", 72)
    body = data[struct.unpack_from("<L", data, 4)[0]:]
    path = tmp_path / "short_header.blf"
    path.write_bytes(bytes(short) + body)
    got, bad = _read(path)
    assert bad == 0 and _ids(got) == list(range(100))
    # and a zlib bomb in it is still found (python-can reads that header in a way of its own)
    whole = bytes(short) + body
    at, size = _containers(whole)[2]
    path.write_bytes(whole[:at] + _bomb(64) + whole[at + size + size % 4:])
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if i // 10 != 2]


def test_false_container_headers_in_a_row_are_each_a_bad_block(tmp_path):
    data = _write(tmp_path / "good.blf", 10, 480).read_bytes()
    header_bytes = struct.unpack_from("<L", data, 4)[0]
    fake = struct.pack("<4sHHLL", b"LOBJ", 16, 1, 0x00FFFF00, LOG_CONTAINER) + struct.pack("<H6xL4x", 2, 0)
    path = tmp_path / "fakes.blf"
    path.write_bytes(data[:header_bytes] + fake * 8192 + data[header_bytes:])  # 256 kB of them, then the log
    got, bad = _read(path)
    assert bad == 8192 and _ids(got) == list(range(10))


def test_frames_whose_data_reads_lobj_resume_at_a_real_object(tmp_path):
    path = tmp_path / "lobj.blf"
    with can.BLFWriter(str(path), max_container_size=100) as w:
        for i in range(60):
            w.on_message_received(can.Message(timestamp=1.0 + i, arbitration_id=0x100 + i,
                                              data=b"LOBJ\x10\x00\x01\x00", is_extended_id=False))
    data = bytearray(path.read_bytes())
    at, size = _containers(bytes(data))[4]
    data[at + 32:at + size] = b"\xff" * (size - 32)
    path.write_bytes(bytes(data))
    got, bad = _read(path)
    assert bad == 1
    assert [m.arbitration_id - 0x100 for m in got] == [i for i in range(60) if i not in _lost(60, 100, 4)]
    assert all(bytes(m.data) == b"LOBJ\x10\x00\x01\x00" for m in got)


def _mixed(n: int) -> list[can.Message]:
    rng = random.Random(7)
    out = []
    for i in range(n):
        t, kind = 1.0 + i * 0.001, i % 4
        if kind == 0:
            out.append(can.Message(timestamp=t, arbitration_id=rng.randrange(0x800), is_extended_id=False,
                                   data=bytes(rng.randrange(256) for _ in range(rng.randrange(9))),
                                   channel=rng.randrange(3), is_rx=rng.random() < 0.5))
        elif kind == 1:
            out.append(can.Message(timestamp=t, arbitration_id=rng.randrange(1 << 29), is_extended_id=True,
                                   is_fd=True, bitrate_switch=True, channel=0,
                                   data=bytes(rng.randrange(256) for _ in range(rng.choice([0, 12, 64])))))
        elif kind == 2:
            out.append(can.Message(timestamp=t, arbitration_id=0x7FF, is_error_frame=True, data=b"\x01\x02",
                                   dlc=2, channel=1))
        else:
            out.append(can.Message(timestamp=t, arbitration_id=0x123, is_remote_frame=True, dlc=4, channel=0))
    return out


def _fields(m: can.Message) -> tuple:
    return (m.timestamp, m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.is_fd,
            m.bitrate_switch, m.error_state_indicator, m.dlc, bytes(m.data), m.channel, m.is_rx)


@pytest.mark.parametrize("container_bytes", [100, 333, 4096, 128 * 1024])
@pytest.mark.parametrize("level", [-1, 0])
def test_a_whole_log_gives_what_python_cans_reader_gives(tmp_path, container_bytes, level):
    path = tmp_path / "mixed.blf"
    with can.BLFWriter(str(path), max_container_size=container_bytes, compression_level=level) as w:
        for i, m in enumerate(_mixed(600)):
            w.on_message_received(m)
            if i % 97 == 0:
                w.log_event("a marker, LOBJ in its text", m.timestamp)  # an object python-can skips
    want = [_fields(m) for m in can.BLFReader(str(path))]
    got, bad = _read(path)
    assert bad == 0 and len(want) == 600 and [_fields(m) for m in got] == want


def test_a_container_whose_type_field_is_broken_is_a_bad_block(tmp_path):
    data = bytearray(_write(tmp_path / "good.blf", 100, 480).read_bytes())
    at = _containers(bytes(data))[3][0]
    data[at + 12] = 11  # python-can would skip it as an object of another kind, without a word
    path = tmp_path / "kind.blf"
    path.write_bytes(bytes(data))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if i // 10 != 3]


@pytest.mark.parametrize("size", [32, 47, 57, 144])  # a CAN_MESSAGE (v1 headers) is 48 bytes
def test_a_frame_object_of_a_size_it_cannot_have_cuts_its_container_there(tmp_path, size):
    data = _write(tmp_path / "good.blf", 100, 480).read_bytes()
    objects = bytearray(_inflated(data, 3))
    objects[5 * 48 + 8:5 * 48 + 12] = struct.pack("<L", size)  # frame 35's size field
    path = tmp_path / "frame_size.blf"
    path.write_bytes(_rewrite(data, 3, bytes(objects)))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [i for i in range(100) if not 35 <= i < 40]


@pytest.mark.parametrize("cut", [1, 3])  # the first bytes of "LOBJ"
def test_a_log_cut_in_an_objects_signature_at_a_containers_end_is_counted(tmp_path, cut):
    frame = _inflated(_write(tmp_path / "one.blf", 1, 480).read_bytes(), 0)
    assert len(frame) == 48
    path = tmp_path / "cut.blf"
    head = _write(tmp_path / "good.blf", 10, 480).read_bytes()
    path.write_bytes(head + _container(frame * 2 + frame[:cut]))
    got, bad = _read(path)
    assert bad == 1 and _ids(got) == [*range(10), 0, 0]
