"""A one-shot event-loop timer with microsecond resolution, for collection windows shorter than a millisecond.

`loop.call_at` cannot time a 150 µs window: uvloop (the service's loop) counts timers in whole milliseconds and
runs a delay under 0.5 ms at once (`call_soon`), and asyncio's epoll selector rounds every wait up to the next
millisecond. On Linux a timerfd (CLOCK_MONOTONIC, nanoseconds) watched by the loop (`add_reader`) wakes the loop
when the window ends, whatever the loop is; elsewhere the timer falls back to `loop.call_at` (and its
millisecond granularity, stated by `precise`).
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import os
import sys
import time
import weakref
from collections.abc import Callable
from typing import Any


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc_timerfd() -> tuple[Callable[[], int], Callable[[int, int], None]] | None:
    """(create, settime(fd, ns)) through libc, or None where there is no timerfd."""
    if not sys.platform.startswith("linux"):
        return None
    if hasattr(os, "timerfd_create"):  # Python 3.13+
        flags = os.TFD_NONBLOCK | os.TFD_CLOEXEC  # type: ignore[attr-defined]

        def create_os() -> int:
            return int(os.timerfd_create(time.CLOCK_MONOTONIC, flags=flags))  # type: ignore[attr-defined]

        def settime_os(fd: int, ns: int) -> None:
            os.timerfd_settime_ns(fd, initial=ns)  # type: ignore[attr-defined]

        return create_os, settime_os
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        create_c = libc.timerfd_create
        settime_c = libc.timerfd_settime
    except (OSError, AttributeError):
        return None
    create_c.argtypes = [ctypes.c_int, ctypes.c_int]
    create_c.restype = ctypes.c_int
    settime_c.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec), ctypes.c_void_p]
    settime_c.restype = ctypes.c_int
    flags = os.O_NONBLOCK | os.O_CLOEXEC  # TFD_NONBLOCK, TFD_CLOEXEC have the same values

    def create() -> int:
        fd = int(create_c(time.CLOCK_MONOTONIC, flags))
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
        return fd

    def settime(fd: int, ns: int) -> None:
        spec = _Itimerspec(_Timespec(0, 0), _Timespec(ns // 1_000_000_000, ns % 1_000_000_000))
        if settime_c(fd, 0, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))

    return create, settime


_TIMERFD = _libc_timerfd()


class TickTimer:
    """One-shot timer on one event loop: `arm(delay_s)` (re-arming replaces the previous time), `disarm()`."""

    def __init__(self, loop: asyncio.AbstractEventLoop, callback: Callable[[], Any]):
        self.loop = loop
        self.callback = callback
        self._handle: asyncio.TimerHandle | None = None
        self._fd: int | None = None
        if _TIMERFD is not None:
            try:
                fd = _TIMERFD[0]()
            except OSError:
                fd = None
            if fd is not None:
                try:
                    loop.add_reader(fd, self._fired)
                except (NotImplementedError, RuntimeError):  # a loop without add_reader (Windows proactor)
                    os.close(fd)
                else:
                    self._fd = fd
                    # a timer dropped with its (closed) loop, never closed, still releases its descriptor
                    self._finalizer = weakref.finalize(self, os.close, fd)

    @property
    def precise(self) -> bool:
        """True where the timer has microsecond resolution (a timerfd), False on loop.call_at's milliseconds."""
        return self._fd is not None

    def arm(self, delay_s: float) -> None:
        fd = self._fd
        if fd is not None:
            assert _TIMERFD is not None
            _TIMERFD[1](fd, max(int(delay_s * 1e9), 1))  # 0 would disarm: the earliest is 1 ns from now
            return
        if self._handle is not None:
            self._handle.cancel()
        self._handle = self.loop.call_later(max(delay_s, 0.0), self._called)

    def disarm(self) -> None:
        fd = self._fd
        if fd is not None:
            assert _TIMERFD is not None
            _TIMERFD[1](fd, 0)  # also clears an expiry not yet read: _fired then reads nothing
            return
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None

    def _fired(self) -> None:
        try:
            os.read(self._fd, 8)  # type: ignore[arg-type]
        except (BlockingIOError, TypeError):  # disarmed or re-armed after it fired: not this expiry's turn
            return
        self.callback()

    def _called(self) -> None:
        self._handle = None
        self.callback()

    def close(self) -> None:
        self.disarm()
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(RuntimeError, ValueError, OSError):  # the loop may be closed already
                self.loop.remove_reader(fd)
            self._finalizer.detach()
            os.close(fd)
