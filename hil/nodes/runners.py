"""The plant and TCU nodes on a bus: the shells around :class:`PlantApplication` and
:class:`TcuApplication`."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can

from ecu.bus.frames import EngineAir, EngineTorque
from ecu.errors import EcuDobError
from ecu.node.runner import NodeStats, send_all
from ecu.node.step import Outgoing, Step
from hil.faults import FaultInjector, InjectingBus
from hil.nodes.pacing import Pacing, run_events
from hil.nodes.plant import PlantApplication
from hil.nodes.tcu import TcuApplication


class PartnersMissingError(EcuDobError):
    """The plant's partners did not announce themselves within the start timeout."""


@dataclass(frozen=True)
class Handshake:
    """The plant's side of the start-up handshake and of the lockstep pace.

    Before its first crank event the plant waits until the ECU has announced itself (an
    ``EcuStatus``) and the TCU's first ``requests`` requests have come after that (so the
    ECU has them), at most ``timeout_s``. In lockstep it then also waits, before each
    event k, for the TCU's request for stroke ``k + horizon`` (the one the ECU needs at k):
    the TCU can lag by up to its lead, never behind. After an ``ecu-restart`` window (the
    strokes in ``restarts``) it waits for the restarted ECU to announce itself again.

    Attributes
    ----------
    timeout_s : float
        Longest wait for the partners, s.
    requests : int
        The TCU's first requests (``tcu.lead_strokes`` + the preview horizon).
    horizon : int
        The ECU's preview horizon, strokes.
    restarts : tuple of int
        Crank events before which a restarted ECU is awaited (lockstep).
    bus : str
        The bus, for the message.
    """

    timeout_s: float
    requests: int
    horizon: int
    restarts: tuple[int, ...] = field(default_factory=tuple)
    bus: str = ""


def wait_for_partners(
    bus: can.BusABC,
    app: PlantApplication,
    handshake: Handshake,
    *,
    stop: Callable[[], bool] = lambda: False,
) -> float:
    """Receive until the ECU and the TCU have announced themselves (see
    :class:`Handshake`); return the time it took, s.

    Raises
    ------
    PartnersMissingError
        After ``timeout_s``: one line naming who is missing.
    """
    t0 = time.perf_counter()
    t_end = t0 + handshake.timeout_s
    first, n = app.k, handshake.requests
    partners = app.partners
    while not partners.ready(first, n) and not stop():
        left = t_end - time.perf_counter()
        if left <= 0:
            who = " and ".join(partners.missing(first, n))
            raise PartnersMissingError(
                f"waited {handshake.timeout_s:g} s for {who} on {handshake.bus or 'the bus'}"
            )
        msg = bus.recv(timeout=min(left, 0.1))
        if msg is not None:
            app.on_message(msg)
    partners.started()
    return time.perf_counter() - t0


@dataclass
class PaceCounts:
    """What the lockstep pace did (the plant report's ``tcu_waits``, ``tcu_late``,
    ``ecu_restarts_awaited``)."""

    tcu_waits: int = 0
    tcu_late: int = 0
    ecu_restarts: int = 0


def run_plant(
    bus: can.BusABC,
    app: PlantApplication,
    strokes: int,
    *,
    pacing: Pacing,
    period_s: float,
    command_timeout_s: float,
    stop: Callable[[], bool] = lambda: False,
    on_receive: Callable[[can.Message], object] | None = None,
    injector: FaultInjector | None = None,
    handshake: Handshake | None = None,
    counts: PaceCounts | None = None,
) -> float:
    """Run ``strokes`` crank events on ``bus`` (see :func:`hil.nodes.pacing.run_events`);
    return the elapsed wall time, s (from the first event: the handshake is not in it).

    With an ``injector`` the plant's frames go out through its faults, received commands
    come in through them, the frames they add (an attacker's, babble, flood) are sent at
    each event, and ``plant-restart`` makes the stroke index jump. With a ``handshake`` the
    plant first waits for its partners (:func:`wait_for_partners`) and, in lockstep, paces
    the TCU: the next event waits (at most the command timeout) until the TCU's request the
    ECU needs then is in; a TCU that let that timeout pass is not waited for until it is in
    step again (its silence is the ECU's to detect, not the plant's to wait out).
    """
    stats = NodeStats()
    pace = counts if counts is not None else PaceCounts()
    out_bus: can.BusABC = bus
    if injector is not None:
        out_bus = InjectingBus(bus, injector, lambda: app.plant.k)
    partners = app.partners
    own_ids = {app.codec.frame_id(EngineTorque), app.codec.frame_id(EngineAir)}
    lockstep = pacing == "lockstep" and handshake is not None
    horizon = handshake.horizon if handshake is not None else 0
    restarts: Sequence[int] = handshake.restarts if handshake is not None else ()
    in_step = lockstep  # the TCU answers in time (else it is not waited for)
    waited_at: int | None = None
    statuses_before = 0  # EcuStatus frames heard before the last event

    def request_in(k: int) -> bool:
        up_to = partners.request_up_to
        return up_to is not None and up_to >= k + horizon

    def has_command(k: int) -> bool:
        nonlocal in_step, waited_at
        if not app.has_command(k):
            return False
        if not in_step:
            if lockstep and request_in(k):
                in_step = True  # heard in time again: paced again from now on
            return True
        if request_in(k):
            return True
        if waited_at != k:  # the command is in, the TCU's request is not: wait for it
            waited_at = k
            pace.tcu_waits += 1
        return False

    def serve(until: float, done: Callable[[], bool]) -> None:
        while not done() and (now := time.perf_counter()) < until:
            msg = bus.recv(timeout=until - now)
            if msg is not None:
                if on_receive is not None:
                    on_receive(msg)
                own = msg.arbitration_id in own_ids  # a bus that echoes the sender's frames
                got = [msg] if injector is None or own else injector.received(msg, app.plant.k)
                for m in got:
                    app.on_message(m)

    def await_restarted_ecu(k: int) -> None:
        """Lockstep, after an ecu-restart window: the restarted ECU announces itself."""
        pace.ecu_restarts += 1
        assert handshake is not None
        t_end = time.perf_counter() + handshake.timeout_s
        serve(t_end, lambda: partners.ecu_statuses > statuses_before or stop())
        if partners.ecu_statuses <= statuses_before and not stop():
            print(
                f"hil plant: the ECU did not announce itself within {handshake.timeout_s:g} s "
                f"after its restart (stroke {k}); running on without it",
                file=sys.stderr,
                flush=True,
            )

    def event() -> None:
        nonlocal in_step, statuses_before
        k = app.plant.k
        if lockstep:
            if in_step and not request_in(app.k):
                in_step = False  # the command timeout passed without the TCU's request
                pace.tcu_late += 1
            if app.k in restarts:
                await_restarted_ecu(app.k)
            statuses_before = partners.ecu_statuses
        if injector is not None and (jump := injector.node_fault("plant-restart", k)):
            app.first_stroke += jump.arg
        send_all(out_bus, [Outgoing(f) for f in app.event()], stats)
        if injector is not None:
            send_all(bus, [Outgoing(f) for f in injector.due(k)], stats)

    return run_events(
        strokes,
        pacing=pacing,
        period_s=period_s,
        command_timeout_s=command_timeout_s,
        event=event,
        serve=serve,
        has_command=has_command,
        stop=stop,
    )


class TcuWithFaults:
    """The TCU application behind its ``--fault`` injector (a node process): what the
    injector adds by itself — delayed requests coming due, a spoofer's requests — goes on
    the wire once per crank event, beside the TCU's own frames (which pass through the
    faults in :class:`~hil.faults.InjectingBus`).

    Parameters
    ----------
    app : TcuApplication
        The TCU.
    bus : InjectingBus
        Its bus, with the injector (stroke clock: ``app.events``).
    """

    def __init__(self, app: TcuApplication, bus: InjectingBus) -> None:
        self.app = app
        self.bus = bus
        self._events = app.events

    def on_message(self, msg: can.Message, t_ns: int) -> Step:
        """See :meth:`TcuApplication.on_message`; at a new crank event the injector's due
        frames are sent first."""
        step = self.app.on_message(msg, t_ns)
        if self.app.events != self._events:
            self._events = self.app.events
            self.bus.send_due()
        return step

    def on_timer(self, t_ns: int) -> Step:
        """See :meth:`TcuApplication.on_timer`."""
        return self.app.on_timer(t_ns)

    def next_deadline_ns(self) -> int | None:
        """See :meth:`TcuApplication.next_deadline_ns`."""
        return self.app.next_deadline_ns()
