"""Recorded CAN logs (shell): the candump ``.log`` writer of a recording and the frames of any log
python-can reads, for ``obu replay``. Outside bytes: an unreadable line or record is counted in
``LogFrames.bad_lines``, a file that is no log is a ValueError; never a crash. In a text log
(candump ``.log``, ``.asc``, ``.trc``, ``.csv``) the frames after a bad line are read too, in a
``.blf`` the frames after a bad block (obu/io/blflog.py); in another binary log (``.mf4``) the
replay ends at a bad record."""

from __future__ import annotations

import io
import itertools
import logging
import re
from collections.abc import Iterator
from pathlib import Path

import can

from obu.io.blflog import read_blf
from obu.io.logpace import worth_logging

log = logging.getLogger(__name__)

TEXT_LOGS = {".asc": can.ASCReader, ".trc": can.TRCReader, ".csv": can.CSVReader}  # besides candump's
MAX_HEADER_LINES = 1000  # a header given again to each reader after a bad line is at most this long


def open_recorder(path: str | Path) -> can.Listener:
    """A candump ``.log`` writer (python-can's Logger picks CanutilsLogWriter by suffix)."""
    p = Path(path)
    if p.suffix != ".log":
        raise ValueError(f"{p}: recordings are candump .log files")
    p.parent.mkdir(parents=True, exist_ok=True)
    return can.Logger(str(p))


class LogFrames:
    """Frames of a recorded log in file order. A candump ``.log`` is read line by line so that an
    unreadable line is skipped and counted in ``bad_lines`` instead of ending the replay."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such CAN log")
        self.bad_lines = 0

    def __iter__(self) -> Iterator[can.Message]:
        reader_class = TEXT_LOGS.get(self.path.suffix.lower())
        if reader_class is not None:
            yield from self._text_records(reader_class)
            return
        if self.path.suffix.lower() == ".blf":
            yield from self._blf_records()
            return
        if self.path.suffix != ".log":
            yield from self._records()
            return
        with self.path.open("r", encoding="utf-8", errors="replace") as f:
            for lineno, line in enumerate(f, 1):
                if not line.strip() or line.lstrip().startswith("#"):
                    continue
                try:
                    msgs, why = list(can.CanutilsLogReader(io.StringIO(line))), "no frame"
                except (ValueError, IndexError, TypeError) as exc:
                    msgs, why = [], str(exc)
                if msgs and _too_wide_id(line):
                    msgs, why = [], "an id of more than 8 hex digits"
                if not msgs:
                    self.bad_lines += 1
                    if worth_logging(self.bad_lines):
                        log.warning("%s:%d: unreadable line skipped: %s (%d so far)", self.path, lineno,
                                    why, self.bad_lines)
                    continue
                yield from msgs

    def _records(self) -> Iterator[can.Message]:
        """The frames of another binary log python-can reads as a whole (mf4, ...). Its readers
        fail in their own ways on broken bytes (struct.error, zlib.error, a missing optional
        library): a log that cannot be opened is a ValueError, a record that cannot be read ends
        the replay there, counted in ``bad_lines``."""
        try:
            reader = can.LogReader(str(self.path))
        except Exception as exc:  # any reader's failure on outside bytes
            raise ValueError(f"{self.path}: not a readable CAN log ({type(exc).__name__}: {exc})") from None
        try:
            yield from reader
        except Exception as exc:  # as above, for a record
            self.bad_lines += 1
            log.warning("%s: stopped at an unreadable record (%s: %s); the frames after it are not read",
                        self.path, type(exc).__name__, exc)
        finally:
            reader.stop()

    def _blf_records(self) -> Iterator[can.Message]:
        """The frames of a ``.blf`` (obu/io/blflog.py): a block that cannot be read is skipped and
        counted in ``bad_lines``, the frames after it read."""
        def bad(why: str) -> None:
            self.bad_lines += 1
            if worth_logging(self.bad_lines):
                log.warning("%s: %s (%d so far)", self.path, why, self.bad_lines)
        yield from read_blf(self.path, bad)

    def _text_records(self, reader_class: type) -> Iterator[can.Message]:
        """The frames of a text log python-can reads (asc, trc, csv): its reader stops at a line it
        cannot read (its generator ends with the error), so a new reader goes on after that line,
        given the lines before the first frame again (the format's header: base, start time,
        columns)."""
        with self.path.open("r", encoding="utf-8", errors="replace") as f:
            feed = _LineFeed(f)
            header: list[str] | None = None
            while True:
                feed.restart(header or [])
                try:
                    for msg in reader_class(feed):
                        if header is None:
                            header = feed.taken[:-1]
                        yield msg
                    return
                except Exception as exc:  # any reader's failure on a line of outside bytes
                    if not feed.took_new:  # the header given again fails by itself: counted before
                        return
                    self.bad_lines += 1
                    if worth_logging(self.bad_lines):
                        log.warning("%s:%d: unreadable line skipped (%s: %s; %d so far)", self.path,
                                    feed.lineno, type(exc).__name__, exc, self.bad_lines)
                    if header is None:
                        header = feed.taken[:-1]


class _LineFeed:
    """A text log's lines as a file for python-can's readers, from the header given and then the
    file's lines not yet taken; ``taken`` (the lines taken since the restart until a frame came),
    ``lineno`` (the file's last line taken) and ``took_new`` (any since the restart)."""

    def __init__(self, f: io.TextIOBase) -> None:
        self._file = f
        self._lines: Iterator[str] = iter(())
        self.lineno = 0
        self.taken: list[str] = []
        self.took_new = False

    def restart(self, header: list[str]) -> None:
        self._lines = itertools.chain([(None, line) for line in header], self._from_file())
        self.taken, self.took_new = [], False

    def _from_file(self) -> Iterator[tuple[int | None, str]]:
        for line in self._file:
            self.lineno += 1
            yield self.lineno, line

    def __iter__(self) -> Iterator[str]:
        return self

    def __next__(self) -> str:
        n, line = next(self._lines)
        if n is not None:
            self.took_new = True
        if len(self.taken) < MAX_HEADER_LINES:
            self.taken.append(line)
        return line

    def readline(self) -> str:
        return next(self, "")

    def close(self) -> None:
        """(python-can's reader closes its file at the end; the log's own ``with`` does.)"""


_CANDUMP_ID = re.compile(r"\s*\(\S*\)\s+\S+\s+([0-9A-Fa-f]*)#")


def _too_wide_id(line: str) -> bool:
    """An id of more than 8 hex digits (29 bits and candump's flags): python-can would mask it to
    29 bits, or read its high bits as an error frame, where the line is simply not a frame."""
    m = _CANDUMP_ID.match(line)
    return m is not None and len(m.group(1)) > 8


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Frames of a recorded log, in file order (bad lines skipped, see ``LogFrames``)."""
    return iter(LogFrames(path))
