"""The platform's ends of a sandbox host's pipes: the wire, one request out and one reply in;
and the log, which keeps the first :data:`LOG_CAP` bytes of what the vendor prints.

A host owes exactly one reply frame to each request. Anything else it writes is a frame the
platform did not ask for: an answer to a tick not yet sent, a second ``Welcome``, a spontaneous
``Ready``. :meth:`Channel.unsolicited` finds it between a reply and the next request, when the
host owes nothing: whatever was read past the last reply, and whatever is readable on the pipe at
a zero-timeout poll. A reply that is still in flight when the platform starts to read (the
answer to the current tick arriving in two chunks) is read whole by :meth:`Channel.read` and is
never looked at as a stray: the check runs only after a reply has been read in full.
"""

from __future__ import annotations

import os
import select
import time
from pathlib import Path

from cloudapc.wire import (
    MAX_FRAME,
    Answer,
    Failure,
    Ready,
    RequestMessage,
    Welcome,
    WireError,
    decode_reply,
    encode,
    parse_length,
)

LOG_CAP = 64 << 10  # bytes of a vendor's prints kept per sandbox start
_EVENTS = select.POLLHUP | select.POLLERR
_CHUNK = 65536


def describe(data: bytes) -> str:
    """What a stray piece of the wire holds, for a verdict: its first frame when that is whole
    and valid, else how much of a frame it is."""
    if len(data) < 4:
        return f"{len(data)} bytes of a frame header"
    try:
        n = parse_length(data[:4])
        if len(data) < 4 + n:
            return f"{len(data) - 4} bytes of a frame of {n}"
        first = f"{decode_reply(data[4:4 + n])!r:.120}"
    except WireError as exc:
        return str(exc)
    more = len(data) - 4 - n
    return first + (f", then {more} more bytes" if more else "")


class Channel:
    """The two pipes of one sandbox start; ``Channel()`` is a closed one. ``rfd`` is blocking
    and read only after a poll; ``wfd`` non-blocking, so a host that stops reading costs the
    platform no more than the request's deadline."""

    def __init__(self, rfd: int = -1, wfd: int = -1) -> None:
        self.rfd, self.wfd = rfd, wfd
        self._buf = bytearray()
        # poll, not select: no limit on a descriptor's number; registered once per start
        self._readable = select.poll()
        self._writable = select.poll()
        if rfd >= 0 and wfd >= 0:
            os.set_blocking(wfd, False)
            self._readable.register(rfd, select.POLLIN | _EVENTS)
            self._writable.register(wfd, select.POLLOUT | _EVENTS)

    def close(self) -> None:
        for fd in (self.rfd, self.wfd):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.rfd = self.wfd = -1  # never reuse a number the system may hand out again
        self._buf.clear()

    def send(self, message: RequestMessage, deadline: float) -> None:
        """Write one frame without ever blocking past ``deadline`` (a host that stops reading
        fills the pipe): TimeoutError then; WireError when the pipe is broken."""
        if self.wfd < 0:
            raise WireError("the host's channel is closed")
        data = memoryview(encode(message))
        while data:
            try:
                n = os.write(self.wfd, data)
            except BlockingIOError:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._writable.poll(remaining * 1000.0):
                    raise TimeoutError from None
                continue
            except OSError as exc:
                raise WireError(f"the host's channel is broken ({exc.__class__.__name__})"
                                ) from None
            data = data[n:]

    def read(self, deadline: float) -> Welcome | Ready | Answer | Failure:
        """One reply frame, or TimeoutError / EOFError / WireError. Bytes read past it stay in
        the buffer, where :meth:`unsolicited` finds them."""
        if self.rfd < 0:
            raise EOFError("the host's channel is closed")
        need = 4
        while True:
            if len(self._buf) >= 4:
                need = 4 + parse_length(bytes(self._buf[:4]))
                if len(self._buf) >= need:
                    body = bytes(self._buf[4:need])
                    del self._buf[:need]
                    return decode_reply(body)
            # past the deadline, still take what is already there (a zero-timeout poll):
            # an answer that came in time must not be lost to another vendor's slowness
            if not self._readable.poll(max(0.0, deadline - time.monotonic()) * 1000.0):
                raise TimeoutError
            chunk = os.read(self.rfd, max(_CHUNK, need - len(self._buf)))
            if not chunk:
                raise EOFError("the host closed its channel")
            self._buf += chunk
            if len(self._buf) > MAX_FRAME + 4:
                raise WireError(f"more than {MAX_FRAME} bytes in one answer")

    def unsolicited(self) -> str | None:
        """What the host has written that no request asked for, described; None when nothing
        is there. Call it only when the host owes no reply (before a request goes out, or right
        after a reply was read). One zero-timeout poll: a closed pipe is not a frame (the next
        read reports it)."""
        if self.rfd >= 0 and self._readable.poll(0):
            try:
                self._buf += os.read(self.rfd, _CHUNK)
            except OSError:
                pass
        return describe(bytes(self._buf)) if self._buf else None


def drain(fd: int, path: Path | None) -> None:
    """Copy a host's stdout/stderr into its log, up to LOG_CAP bytes; discard the rest."""
    kept = 0
    out = path.open("ab") if path is not None else None
    try:
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            if out is not None and kept < LOG_CAP:
                piece = chunk[: LOG_CAP - kept]
                out.write(piece)
                kept += len(piece)
                if kept >= LOG_CAP:
                    out.write(b"\n[cloudapc: log truncated]\n")
                out.flush()
    finally:
        os.close(fd)
        if out is not None:
            out.close()
