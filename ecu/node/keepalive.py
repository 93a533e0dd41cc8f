"""The ECU's keep-alive memory: its last operating point, kept across a restart.

An engine ECU that resets while the engine runs (a watchdog, a brown-out, a software
update) must not start as if the engine were cold: the last operating point lives in
memory that survives the reset (no-init RAM, or NVM written at shutdown), guarded by a
checksum and a validity window. Here it is a small JSON file, written atomically (a
temporary file beside it, then ``os.replace``): in slack time every
:data:`SAVE_EVERY_STROKES` strokes and at an orderly stop, so even a killed process leaves
the point of at most that many strokes ago.

What is kept: the last stroke commanded, the air command the engine holds since (the plant
holds the last command while no new one comes), the disturbance estimate, the mode, and
the torque requests not yet used. A restarted ECU (``ecu run --keep-alive FILE``) restores
them at the first crank event it receives — if that event is at most
:data:`MAX_AGE_STROKES` after the stored one — so its first command is rate-limited from
the command the engine holds and its observer starts at the estimate it had; otherwise it
starts cold, from the operating point the engine reports (as a first start does).

With authenticated frames (``bus.secoc``) the file also keeps the freshness counters, which
must never go back: restored at once (before the first announcement), whatever the age of
the point, with each sent counter advanced by :data:`FRESHNESS_MARGIN` — more values than
the ECU can send between two saves, fewer than a receiver's acceptance window — so a
restarted ECU never reuses a value its receivers have accepted (AUTOSAR keeps them in NVM).
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from ecu.bus.frames import EngineAir, EngineTorque
from ecu.control import Mode
from ecu.io import discard, publish, stage
from ecu.node.app import EcuApplication
from ecu.node.step import EcuStep
from ecu.report import Report, optional
from ecu.supervision import unwrap

FORMAT = "ecu-dob keep-alive 1"
"""The file's format tag (a file of another format is not restored)."""

SAVE_EVERY_STROKES = 50
"""Strokes between two saves while running (1 s at 1500 rpm), besides the one at the stop."""

FRESHNESS_MARGIN = 8 * SAVE_EVERY_STROKES
"""Values each sent freshness counter is advanced by when it is restored: at most three
frames a stroke go out between two saves (command, status, ignition), well under the
default acceptance window of 1024."""

MAX_AGE_STROKES = 500
"""A stored point is restored only if the first crank event after the restart is at most
this many strokes after it (10 s at 1500 rpm, 4 cylinders): beyond, the engine has moved on
and the ECU starts cold."""


@dataclass
class OperatingPoint(Report):
    """The ECU's last operating point (the content of the keep-alive file).

    Attributes
    ----------
    stroke : int
        Last stroke commanded (crank event k, unwrapped).
    air_mg : float
        The air command for stroke k + 1, mg: what the engine holds until a new one comes.
    disturbance_mg : float
        The observer's estimate d̂[k], mg.
    mode : str
        The applied mode (:class:`ecu.control.Mode` name).
    requests : dict of str to float
        Torque requests not used yet, N·m, by target stroke (unwrapped, as text: JSON keys).
    freshness : dict or None
        With SecOC, the freshness counters ``{"sent": {…}, "accepted": {…}}`` by message.
    """

    stroke: int
    air_mg: float
    disturbance_mg: float
    mode: str
    requests: dict[str, float] = field(default_factory=dict)
    freshness: dict[str, dict[str, int]] | None = optional()

    def checksum(self) -> int:
        """CRC-32 of the canonical JSON of the point (a torn or edited file fails it)."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return zlib.crc32(text.encode("utf-8"))


@dataclass
class KeepAliveReport(Report):
    """The ``keep_alive`` object of ``ecu run --json``.

    Attributes
    ----------
    restored : bool
        The ECU started warm from a stored operating point.
    reason : str
        Why it did or did not (``restored``, ``no file``, ``too old (… strokes)``, …).
    stored_stroke : int or None
        The stroke of the stored point.
    first_stroke : int or None
        The first crank event after the start.
    freshness_restored : bool
        With SecOC: the freshness counters came from the file (advanced by
        :data:`FRESHNESS_MARGIN`), whatever the point's age.
    saves : int
        Times the point was written.
    save_errors : int
        Writes that failed (the disk): the ECU runs on, without a fresh point.
    """

    restored: bool = False
    reason: str = "no file"
    stored_stroke: int | None = optional()
    first_stroke: int | None = optional()
    freshness_restored: bool = False
    saves: int = 0
    save_errors: int = 0


def load_point(path: Path) -> tuple[OperatingPoint | None, str]:
    """The stored point and why it is usable or not (never raises: a bad keep-alive memory
    means a cold start, as in an ECU whose no-init RAM fails its checksum)."""
    if not path.exists():
        return None, "no file"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            return None, "not a keep-alive file"
        p = OperatingPoint.from_json(data["point"])
        p = OperatingPoint(
            stroke=int(p.stroke),
            air_mg=float(p.air_mg),
            disturbance_mg=float(p.disturbance_mg),
            mode=str(p.mode),
            requests={str(int(t)): float(v) for t, v in dict(p.requests).items()},
            freshness=None
            if p.freshness is None
            else {
                side: {str(n): int(v) for n, v in dict(p.freshness[side]).items()}
                for side in ("sent", "accepted")
            },
        )
        if int(data["crc32"]) != p.checksum():
            return None, "checksum mismatch"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return None, f"unreadable ({type(exc).__name__})"
    finite = (p.air_mg, p.disturbance_mg, *p.requests.values())
    if p.mode not in Mode.__members__ or not all(math.isfinite(v) for v in finite):
        return None, "implausible values"
    return p, "stored"


def save_point(path: Path, point: OperatingPoint) -> None:
    """Write the point atomically (a reader sees the old file or the new, never half)."""
    tmp = stage(path)
    try:
        data = {"format": FORMAT, "point": point.to_json(), "crc32": point.checksum()}
        tmp.write_text(json.dumps(data), encoding="utf-8")
        publish(tmp, path)
    except BaseException:
        discard(tmp)
        raise


def current_point(app: EcuApplication) -> OperatingPoint | None:
    """The application's operating point (None before its first command)."""
    out = app.last_output
    if out is None:
        return None
    pending = {str(t): v for t, v in app.schedule.requests.items() if t > out.k}
    secoc = app.codec.secoc
    fresh = None
    if secoc is not None:
        s = secoc.freshness.state()
        fresh = {"sent": dict(s.sent), "accepted": dict(s.accepted)}
    return OperatingPoint(out.k, out.air_command, out.disturbance, out.mode.name, pending, fresh)


class KeepAlive:
    """An ECU application with its keep-alive memory: the same
    :class:`~ecu.node.runner.Application`, restored at its first crank event from
    ``path`` and saved there by :meth:`save` (call it in slack time and at the stop).

    Parameters
    ----------
    app : EcuApplication
        A fresh application.
    path : str or Path
        The keep-alive file (created if missing).
    """

    def __init__(self, app: EcuApplication, path: str | Path) -> None:
        self.app = app
        self.path = Path(path)
        self.point, reason = load_point(self.path)
        self.report = KeepAliveReport(reason=reason)
        if self.point is not None:
            self.report.stored_stroke = self.point.stroke
            self._restore_freshness(self.point)
        self._pending = True  # the first crank event decides warm or cold
        self._ids = {app.codec.frame_id(EngineTorque), app.codec.frame_id(EngineAir)}
        self._saved_at: int | None = None

    # -- the Application protocol ------------------------------------------------------
    def on_message(self, msg: can.Message, t_ns: int) -> EcuStep:
        """See :meth:`EcuApplication.on_message` (the first crank event restores first)."""
        if self._pending and msg.arbitration_id in self._ids:
            self._first_event(msg)
        return self.app.on_message(msg, t_ns)

    def on_timer(self, t_ns: int) -> EcuStep:
        """See :meth:`EcuApplication.on_timer`."""
        return self.app.on_timer(t_ns)

    def next_deadline_ns(self) -> int | None:
        """See :meth:`EcuApplication.next_deadline_ns`."""
        return self.app.next_deadline_ns()

    # -- restore and save -----------------------------------------------------------------
    def _first_event(self, msg: can.Message) -> None:
        frame = self.app.codec.inspect(msg)  # the app's own decode follows: keep freshness
        event = frame.value
        if not frame.ok or not isinstance(event, EngineTorque | EngineAir):
            return  # a broken first frame decides nothing: wait for a good one
        self._pending = False
        p = self.point
        self.report.first_stroke = event.stroke
        if p is None:
            return
        k = unwrap(event.stroke, p.stroke)
        if not 0 < k - p.stroke <= MAX_AGE_STROKES:
            self.report.reason = f"too old ({k - p.stroke} strokes)"
            return
        self._restore(p, event.stroke - k)
        self.report.restored = True
        self.report.reason = "restored"

    def _restore_freshness(self, p: OperatingPoint) -> None:
        secoc = self.app.codec.secoc
        if secoc is None or p.freshness is None:
            return
        from ecu.bus.secoc import FreshnessState

        sent = {n: v + FRESHNESS_MARGIN for n, v in p.freshness.get("sent", {}).items()}
        secoc.freshness.restore(FreshnessState(sent=sent, accepted=p.freshness.get("accepted", {})))
        self.report.freshness_restored = True

    def _restore(self, p: OperatingPoint, shift: int) -> None:
        """Warm start: the controller at the stored point (the engine torque that point
        explains at steady state), the unused requests back in the schedule."""
        app = self.app
        c = app.controller
        torque = c.nominal.steady_state_torque(p.air_mg + p.disturbance_mg)
        c.reset(torque, p.air_mg, Mode[p.mode])
        app.initialised = True
        for target, value in sorted((int(t), v) for t, v in p.requests.items()):
            app.schedule.put(target + shift, value)

    def save(self, *, force: bool = False) -> None:
        """Write the point when :data:`SAVE_EVERY_STROKES` strokes have passed since the last
        write (or now, with ``force``). Never raises: a failed write is counted."""
        out = self.app.last_output
        if out is None:
            return
        if not force and self._saved_at is not None and out.k - self._saved_at < SAVE_EVERY_STROKES:
            return
        point = current_point(self.app)
        assert point is not None
        try:
            save_point(self.path, point)
        except OSError:
            self.report.save_errors += 1
            return
        self._saved_at = point.stroke
        self.report.saves += 1


def keep_alive_json(k: KeepAlive | None) -> dict[str, Any] | None:
    """The ``keep_alive`` object of the ECU's JSON (None without ``--keep-alive``)."""
    return None if k is None else k.report.to_json()
