"""Crash-safe files of results: atomic replacement and an append-only JSON-lines log.

Every file except ``episodes.jsonl`` is written whole, to a temporary file in
the same folder that is flushed, ``fsync``-ed and renamed over the target
(``os.replace`` is atomic on POSIX and Windows), so a reader sees the old file
or the new one, never a mix.

``episodes.jsonl`` grows by whole lines: one ``write`` per line (ending in
``\\n``), ``fsync``-ed at least once a second and when the log is closed.  A
run killed mid-write can leave at most one partial last line;
:meth:`JsonLines.read` ignores it and :meth:`JsonLines.open_for_append`
truncates the file back to its last complete line before appending, so a
resumed run starts from a clean file.  Any other line that cannot be read back
(cut or garbled in the middle of the file, not a JSON object) is an error
naming the file and the line (:class:`DamagedLogError`), never skipped in
silence; :meth:`JsonLines.move_out` moves such lines into another file, kept,
and rewrites the log atomically without them.  Rewriting the whole log after every
episode would cost time quadratic in the number of episodes; appending is
linear and loses at most the episodes of the last second, which the resumed
run recomputes.

JSON floats: ``nan`` is written as ``null`` and ``+-inf`` as the strings
``"inf"`` / ``"-inf"`` (strict JSON has neither); :func:`decode_float`
reverses this.

Files are created with the permissions the process's umask gives a new file
(``0o666 & ~umask``, as ``open`` would), not the ``0o600`` of a bare
:func:`tempfile.mkstemp`.

A folder that one process writes (a results folder, a run directory) is held
with :func:`exclusive_lock`: a second writer is refused with
:class:`FolderLockedError` naming the folder and the holder, instead of
interleaving its files with the first's.  The lock is an advisory
``fcntl.flock`` on a ``.lock`` file, so it is released when the holder exits,
however it exits (``SIGKILL`` included), and a stale ``.lock`` file left behind
locks nothing.  Within one process the lock is re-entrant.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import pickle
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

try:  # POSIX; on other systems the lock is a no-op (see exclusive_lock)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

#: Longest time between two fsyncs of the episode log [s].
FSYNC_INTERVAL = 1.0


def current_umask() -> int:
    """The process's file-mode creation mask (read without changing it where ``/proc`` allows)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[io.BufferedWriter], Any]) -> None:
    """Write ``path`` through ``write(stream)`` into a temporary file in the same folder, then rename it.

    The temporary file gets the mode a plain ``open`` would give (``0o666 &
    ~umask``), is flushed and ``fsync``-ed before :func:`os.replace`, and is
    removed if ``write`` raises, so ``path`` holds the old content or the new,
    never a mix.  Missing parent folders are created.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(handle, 0o666 & ~current_umask())
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda stream: stream.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_pickle(path: str | os.PathLike, obj: Any) -> None:
    """Write a pickle of ``obj`` to ``path`` atomically."""
    atomic_write(path, lambda stream: pickle.dump(obj, stream, protocol=pickle.HIGHEST_PROTOCOL))


class FolderLockedError(RuntimeError):
    """Another process holds the :func:`exclusive_lock` of a folder."""


LOCK_FILE = ".lock"


#: Folders this process holds the lock of: real path -> (pid that took it, nesting depth).
_HELD: dict[str, tuple[int, int]] = {}
_HELD_GUARD = threading.Lock()


@contextlib.contextmanager
def exclusive_lock(folder: str | os.PathLike, what: str = "folder") -> Iterator[Path]:
    """Hold an exclusive, non-blocking lock on ``folder`` for the duration of the ``with`` block.

    The lock is re-entrant within one process: a ``with`` block nested in
    another that holds the same folder (e.g. the command line holding a
    results folder across a run and its report, and the run taking it again)
    passes at once, and the lock is released when the outermost block ends.

    Parameters
    ----------
    folder:
        The folder to lock (created if missing).  The lock lives in
        ``folder/.lock``, which also records the holder's pid and command.
    what:
        What the folder is, for the error message (``"results folder"``,
        ``"run directory"``).

    Raises
    ------
    FolderLockedError
        At once, if another process holds the lock: the message names the
        folder and, where it can be read, the holder's pid and command.
    """
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    key = os.path.realpath(root)
    with _HELD_GUARD:
        pid, depth = _HELD.get(key, (None, 0))
        nested = pid == os.getpid()
        if nested:
            _HELD[key] = (os.getpid(), depth + 1)
    if nested:
        try:
            yield root
        finally:
            with _HELD_GUARD:
                _HELD[key] = (os.getpid(), _HELD[key][1] - 1)
        return
    path = root / LOCK_FILE
    descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        if fcntl is not None:
            try:
                fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(descriptor, 4096, 0).decode("utf-8", "replace").strip()
                detail = f" (held by {holder})" if holder else ""
                raise FolderLockedError(
                    f"{what} {str(root)!r} is in use by another process{detail}; "
                    "wait for it to finish or stop it, then run again"
                ) from None
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"pid {os.getpid()}: {' '.join(_command_line())}\n".encode(), 0)
        with _HELD_GUARD:
            _HELD[key] = (os.getpid(), 1)
        try:
            yield root
        finally:
            with _HELD_GUARD:
                _HELD.pop(key, None)
    finally:
        os.close(descriptor)


def _command_line() -> list[str]:
    return [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv and sys.argv[0] else ["python"]


def encode_floats(value: Any) -> Any:
    """Replace ``nan`` by ``None`` and ``+-inf`` by ``"inf"``/``"-inf"`` anywhere in a JSON-ready value."""
    if isinstance(value, float):
        if math.isnan(value):
            return None
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return value
    if isinstance(value, Mapping):
        # a finite float stays as it is without a call: an episode line holds some sixty of them
        return {
            str(k): v if type(v) is float and math.isfinite(v) else encode_floats(v)  # noqa: E721 - not a subclass
            for k, v in value.items()
        }
    if isinstance(value, (list, tuple, set, frozenset)):
        return [encode_floats(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy array or scalar
        return encode_floats(value.tolist())
    return value


def decode_float(value: Any) -> float:
    """Inverse of :func:`encode_floats` for one number: ``None`` -> ``nan``, ``"inf"`` -> ``inf``."""
    if value is None:
        return math.nan
    if isinstance(value, str):
        if value in ("inf", "-inf"):
            return float(value)
        raise ValueError(f"expected a number, null, 'inf' or '-inf', got {value!r}")
    return float(value)


def dumps(value: Any, indent: int | None = 2) -> str:
    """Strict JSON text of ``value`` (floats encoded by :func:`encode_floats`)."""
    return json.dumps(encode_floats(value), indent=indent, allow_nan=False, sort_keys=False)


def write_json(path: str | os.PathLike, value: Any) -> None:
    """Write ``value`` as strict JSON, atomically."""
    atomic_write_text(path, dumps(value) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file written by :func:`write_json`."""
    with open(path, encoding="utf-8") as stream:
        return json.load(stream)


@dataclass(frozen=True)
class LogLine:
    """One complete line of a :class:`JsonLines` log.

    Attributes
    ----------
    number:
        Line number in the file, from 1.
    raw:
        The line's bytes, ``\\n`` included.
    record:
        The parsed object, ``None`` if the line is damaged.
    problem:
        What is wrong with the line, ``None`` if nothing.
    """

    number: int
    raw: bytes
    record: dict[str, Any] | None
    problem: str | None


class DamagedLogError(ValueError):
    """Complete lines of a JSON-lines log that cannot be read back.

    Parameters
    ----------
    path:
        The log.
    lines:
        The damaged lines (at least one).
    advice:
        What the user can do about it, appended to the message.
    """

    def __init__(self, path: str | os.PathLike, lines: Sequence[LogLine], advice: str = "") -> None:
        self.path = Path(path)
        self.lines = list(lines)
        first = self.lines[0]
        message = f"{self.path}: line {first.number} is damaged: {first.problem}"
        if len(self.lines) > 1:
            others = ", ".join(str(line.number) for line in self.lines[1:11])
            more = ", ..." if len(self.lines) > 11 else ""
            message += f" (and {len(self.lines) - 1} more damaged lines: {others}{more})"
        super().__init__(message + (f"; {advice}" if advice else ""))


def _parse_line(raw: bytes) -> tuple[dict[str, Any] | None, str | None]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        return None, f"not UTF-8 text (byte {error.start})"
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        return None, f"not valid JSON ({error.msg} at column {error.colno})"
    if not isinstance(value, dict):
        return None, f"a JSON {_json_kind(value)}, not an object"
    return value, None


def _json_kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    names: dict[type, str] = {str: "string", list: "list"}
    return names.get(type(value), type(value).__name__)


class JsonLines:
    """An append-only JSON-lines file of records (see the module docstring).

    Parameters
    ----------
    path:
        The ``.jsonl`` file.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._stream: BinaryIO | None = None
        self._last_sync = 0.0

    def read(self) -> list[dict[str, Any]]:
        """All complete lines as dicts; a partial (unterminated) last line is ignored.

        Raises
        ------
        DamagedLogError
            If a complete line is not a JSON object (not UTF-8, not JSON,
            ``null``, a list, ...): the message names the file and the line.
        """
        lines, _ = self.scan()
        damaged = [line for line in lines if line.problem is not None]
        if damaged:
            raise DamagedLogError(self.path, damaged)
        return [line.record for line in lines]  # type: ignore[misc]

    def scan(self, check: Callable[[dict[str, Any]], str | None] | None = None) -> tuple[list[LogLine], bytes]:
        """Every complete line, parsed or with what is wrong with it, and the partial last line.

        Parameters
        ----------
        check:
            Further test of a line that is a JSON object: returns what is
            wrong with the record, or ``None`` if it is fine.

        Returns
        -------
        tuple
            ``(lines, tail)``: one :class:`LogLine` per complete non-blank
            line, and the bytes after the last ``\\n`` (a run killed
            mid-write; ``b""`` if none).
        """
        if not self.path.exists():
            return [], b""
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        lines = []
        for number, raw in enumerate(data[:end].splitlines(keepends=True), start=1):
            if not raw.strip():
                continue
            record, problem = _parse_line(raw)
            if problem is None and check is not None:
                problem = check(record)  # type: ignore[arg-type]
            lines.append(LogLine(number, raw, record if problem is None else None, problem))
        return lines, data[end:]

    def move_out(self, lines: Sequence[LogLine], to: str | os.PathLike, tail: bool = True) -> None:
        """Move ``lines`` (from :meth:`scan`) and, with ``tail``, a partial last line into the file ``to``.

        ``to`` keeps what it held and gets the moved lines appended (a partial
        line completed with ``\\n``), written atomically before this log is
        rewritten atomically without them, so a crash in between leaves the
        lines in both files, never in neither.  The log must not be open for
        appending (hold the folder's :func:`exclusive_lock`).
        """
        if self._stream is not None:
            raise ValueError(f"{self.path} is open for appending; close it before moving lines out")
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        numbers = {line.number for line in lines}
        kept: list[bytes] = []
        moved: list[bytes] = []
        for number, raw in enumerate(data[:end].splitlines(keepends=True), start=1):
            (moved if number in numbers else kept).append(raw)
        if tail and data[end:]:
            moved.append(data[end:] + b"\n")
        elif data[end:]:
            kept.append(data[end:])
        if not moved:
            return
        target = Path(to)
        previous = target.read_bytes() if target.exists() else b""
        if previous and not previous.endswith(b"\n"):
            previous += b"\n"
        atomic_write_bytes(target, previous + b"".join(moved))
        atomic_write_bytes(self.path, b"".join(kept))

    def open_for_append(self) -> None:
        """Trim a partial last line, then open the file for appending."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists():
            with open(self.path, "r+b") as stream:
                data = stream.read()
                keep = data.rfind(b"\n") + 1
                if keep != len(data):
                    stream.truncate(keep)
                    stream.flush()
                    os.fsync(stream.fileno())
        self._stream = open(self.path, "ab")
        self._last_sync = time.monotonic()

    def append(self, record: Mapping[str, Any]) -> None:
        """Append one record as one line (``fsync`` at most every :data:`FSYNC_INTERVAL` seconds)."""
        if self._stream is None:
            raise ValueError(f"{self.path} is not open for appending; call open_for_append() first")
        line = json.dumps(encode_floats(record), allow_nan=False, separators=(",", ":")) + "\n"
        self._stream.write(line.encode("utf-8"))
        self._stream.flush()
        now = time.monotonic()
        if now - self._last_sync >= FSYNC_INTERVAL:
            os.fsync(self._stream.fileno())
            self._last_sync = now

    def close(self) -> None:
        """``fsync`` and close."""
        if self._stream is not None:
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
            self._stream = None

    def __enter__(self) -> JsonLines:
        self.open_for_append()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
