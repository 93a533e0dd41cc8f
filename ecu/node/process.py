"""Running a node as a process: signals, the ready line, the announcement on the bus (the
start-up handshake), the idle timeout, and real-time hygiene (a frozen heap, SCHED_FIFO,
CPU affinity, locked memory).

What needs privileges degrades to one clear warning on stderr: the node still runs, at
normal priority, with its memory pageable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from types import FrameType

import can

from ecu.bus.codec import UnknownNameError
from ecu.bus.frames import EcuStatus, EngineAir, EngineTorque
from ecu.control import Mode
from ecu.errors import ConfigError
from ecu.node.app import EcuApplication
from ecu.node.runner import Beacon
from ecu.report import Report, optional
from ecu.supervision import FaultFlag


class StopFlag:
    """Set by SIGINT, SIGTERM or SIGHUP, by a stroke budget, or by an idle bus: the node
    stops in order and writes its report.

    Parameters
    ----------
    idle_timeout_s : float or None
        Stop when nothing has been received for this long (after the first frame).
    """

    def __init__(self, idle_timeout_s: float | None = None) -> None:
        self.signalled = False
        self.reason = ""
        self.idle_timeout_s = idle_timeout_s if idle_timeout_s else None  # 0: never
        self._last_rx: float | None = None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.signalled = True
        self.reason = signal.Signals(signum).name

    def received(self) -> None:
        """Note that a frame came in."""
        self._last_rx = time.monotonic()

    def idle(self) -> bool:
        """The bus has been quiet for longer than the idle timeout."""
        if self.idle_timeout_s is None or self._last_rx is None:
            return False
        if time.monotonic() - self._last_rx > self.idle_timeout_s:
            self.reason = "idle"
            return True
        return False


def stop_with_parent() -> None:
    """``preexec_fn`` of a child node: the kernel sends it SIGTERM when its parent dies
    (Linux ``PR_SET_PDEATHSIG``), so a bench killed outright leaves no orphans."""
    if sys.platform != "linux":
        return
    import ctypes

    pr_set_pdeathsig = 1
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)


def announce_ready() -> None:
    """Tell a supervising process (the bench) that the bus is open."""
    print("ready", flush=True)
    sys.stdout.flush()


@dataclass
class RealtimeReport(Report):
    """What the node's real-time set-up got (the ``realtime`` object of ``ecu run --json``).

    Attributes
    ----------
    gc_frozen_objects : int or None
        Objects moved to the permanent generation by ``gc.freeze()`` after start-up (None:
        not frozen, ``--no-gc-freeze``).
    gc_collections : int
        Garbage collections the loop made, each in slack time (after a command was sent or
        on an idle bus); the collector is disabled inside the loop.
    rt_priority : int or None
        SCHED_FIFO priority granted (None: normal scheduling).
    cpus : list of int or None
        CPUs the process is pinned to (None: not pinned).
    memory_locked : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` succeeded.
    warnings : list of str
        What was asked for and could not be had.
    latency_p999_us : float or None
        The 99.9th percentile of the command latency, µs (the report's ``latency`` has p50,
        p99 and max).
    """

    gc_frozen_objects: int | None = optional()
    gc_collections: int = 0
    rt_priority: int | None = optional()
    cpus: list[int] | None = optional()
    memory_locked: bool = False
    warnings: list[str] = field(default_factory=list)
    latency_p999_us: float | None = optional()


_MCL_CURRENT = 1
_MCL_FUTURE = 2


def check_cpu(cpu: int) -> None:
    """Refuse a CPU this process may not run on (a one-line :class:`ConfigError`)."""
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if allowed and cpu not in allowed:
        raise ConfigError(f"--cpu {cpu}: not one of the CPUs this process may use {allowed}")


def setup_realtime(
    *,
    rt_priority: int | None = None,
    cpu: int | None = None,
    lock_memory: bool = False,
    report: RealtimeReport | None = None,
) -> RealtimeReport:
    """Pin, prioritise and lock the calling process, as far as it is permitted.

    Parameters
    ----------
    rt_priority : int, optional
        SCHED_FIFO priority, 1…99 (needs CAP_SYS_NICE or an RLIMIT_RTPRIO at least that
        high; otherwise a warning and normal scheduling).
    cpu : int, optional
        Pin the process to this CPU (check it first with :func:`check_cpu`).
    lock_memory : bool
        ``mlockall`` the current and future pages (needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK
        large enough; otherwise a warning).

    Returns
    -------
    RealtimeReport
        What was granted; every refusal is in ``warnings`` and printed on stderr.
    """
    rep = report or RealtimeReport()
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            rep.cpus = sorted(os.sched_getaffinity(0))
        except (OSError, AttributeError) as exc:
            _warn(rep, f"--cpu {cpu}: cannot pin the process ({_reason(exc)}); not pinned")
    if rt_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            rep.rt_priority = rt_priority
        except PermissionError:
            _warn(
                rep,
                f"--rt-priority {rt_priority}: SCHED_FIFO needs CAP_SYS_NICE (root, or "
                "`setcap cap_sys_nice+ep` on the interpreter) or `ulimit -r` >= "
                f"{rt_priority}; running at normal priority",
            )
        except (OSError, AttributeError) as exc:
            _warn(rep, f"--rt-priority {rt_priority}: {_reason(exc)}; running at normal priority")
    if lock_memory:
        err = _mlockall()
        if err is None:
            rep.memory_locked = True
        else:
            _warn(
                rep,
                f"--lock-memory: mlockall failed ({err}); needs CAP_IPC_LOCK or `ulimit -l` "
                "large enough; memory stays pageable",
            )
    return rep


def freeze_heap(report: RealtimeReport | None = None) -> RealtimeReport:
    """After start-up: collect once, then move every live object to the permanent
    generation (``gc.freeze()``), so later collections never walk the start-up heap."""
    rep = report or RealtimeReport()
    gc.collect()
    gc.freeze()
    rep.gc_frozen_objects = gc.get_freeze_count()
    return rep


def _mlockall() -> str | None:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``; the error text, or None on success."""
    if sys.platform != "linux":
        return "only on Linux"
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        return _reason(exc)
    return None


def _reason(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _warn(rep: RealtimeReport, text: str) -> None:
    rep.warnings.append(text)
    print(f"warning: {text}", file=sys.stderr, flush=True)


HELLO_PERIOD_S = 0.1
"""Time between two announcements of a node waiting for its partners, s."""


def ecu_beacon(app: EcuApplication, duration_s: float | None = None) -> Beacon | None:
    """The ECU's announcement for the start-up handshake: an ``EcuStatus`` every
    :data:`HELLO_PERIOD_S` until the engine's first crank event reaches it (for at most
    ``duration_s``, s: the node's idle timeout; None: until then).

    The status says what is true before the first stroke: no torque and no air frame yet
    (``FaultFlags`` torque and air timeout), no command made (``Mode`` limp); its alive
    counter is the ECU's own, continued by the statuses of the strokes. None on a matrix
    without an ``EcuStatus`` (a user's): such an ECU does not announce itself.
    """
    try:
        ids = {app.codec.frame_id(EngineTorque), app.codec.frame_id(EngineAir)}
        hello = EcuStatus(0, 0.0, int(FaultFlag.TORQUE_TIMEOUT | FaultFlag.AIR_TIMEOUT), Mode.LIMP)
        if app.codec.pack(hello) is None:
            return None
    except UnknownNameError:
        return None

    def frames() -> list[can.Message]:
        msg = app.codec.pack(hello)
        return [msg] if msg is not None else []

    return Beacon(frames, lambda m: m.arbitration_id in ids, HELLO_PERIOD_S, duration_s)
