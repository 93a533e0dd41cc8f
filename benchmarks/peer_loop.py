"""The loop a user would write in an afternoon: the reference the ECU is measured against.

A python-can listener; cantools ``decode_message`` / ``encode_message`` with their defaults;
``autosar-e2e`` check and protect; ``scipy.signal.lfilter`` called once per sample with
``zi`` for G̃⁻¹ (the inverse nominal model), Q and the feed-forward; the actuator limits;
one ``ThrottleAirCommand(k+1)`` per stroke. No supervisor, no mode ladder, no status frame,
no stroke-index unwrapping beyond mod 2^16: it does less than the ECU, on purpose.

On the nominal plant without faults it computes the ECU's commands (the benchmark checks
it to a tolerance): the same filters, started at the same steady state from the first
stroke's torque and air, fed the request for stroke k + d + 1 (preview).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can
import cantools
import e2e
import numpy as np
from scipy.signal import lfilter, lfilter_zi

WRAP = 1 << 16


class PeerEcu(can.Listener):  # type: ignore[misc]
    """The straightforward ECU: frames in through ``on_message_received``, commands out
    through ``bus.send``.

    Parameters
    ----------
    bus : can.BusABC
        Where the commands go (anything with ``send``).
    dbc : str
        The CAN matrix.
    inverse : (num, den)
        G̃_nom⁻¹ in powers of z⁻¹.
    q : (num, den)
        The Q filter.
    d : int
        The nominal model's delay, strokes.
    horizon : int
        The feed-forward is fed the request for stroke k + horizon.
    air_min, air_max, rate_max : float
        Actuator range and rate, mg.
    """

    def __init__(
        self,
        bus: Any,
        dbc: str,
        inverse: tuple[list[float], list[float]],
        q: tuple[list[float], list[float]],
        d: int,
        horizon: int,
        air_min: float,
        air_max: float,
        rate_max: float,
    ) -> None:
        self.bus = bus
        self.db = cantools.database.load_file(dbc)
        self.ids = {m.name: m.frame_id for m in self.db.messages}
        self.data_ids = {
            m.frame_id: int(m.dbc.attributes["E2EDataId"].value) for m in self.db.messages
        }
        self.b_inv, self.a_inv = np.asarray(inverse[0]), np.asarray(inverse[1])
        self.b_q, self.a_q = np.asarray(q[0]), np.asarray(q[1])
        self.d, self.horizon = d, horizon
        self.air_min, self.air_max, self.rate_max = air_min, air_max, rate_max
        self.torque: dict[int, float] = {}
        self.air: dict[int, float] = {}
        self.requests: dict[int, float] = {}
        self.started = False
        self.counter = 0
        self.last_command = 0.0
        self.last_reference: float | None = None
        self.commands: list[float] = []  # every command, for the benchmark's check

    def on_message_received(self, msg: can.Message) -> None:
        fid = msg.arbitration_id
        data_id = self.data_ids.get(fid)
        if data_id is None or not e2e.p01.e2e_p01_check(bytearray(msg.data), data_id):
            return
        sig = self.db.decode_message(fid, msg.data)
        if fid == self.ids["TorqueRequest"]:
            self.requests[sig["TargetStroke"]] = sig["TorqueRequest"]
            return
        if fid == self.ids["EngineTorque"]:
            k = sig["StrokeIndex"]
            self.torque[k] = sig["IndicatedTorque"]
        elif fid == self.ids["EngineAir"]:
            k = sig["StrokeIndex"]
            self.air[k] = sig["ThrottleAirMass"]
        else:
            return
        if k in self.torque and k in self.air:
            self.stroke(k, self.torque.pop(k), self.air.pop(k))

    def start(self, y: float, u: float) -> None:
        """Steady state: torque y made by air u."""
        dc_inv = float(np.sum(self.b_inv) / np.sum(self.a_inv))
        v = dc_inv * y
        self.zi_inv = lfilter_zi(self.b_inv, self.a_inv) * y
        self.zi_ff = lfilter_zi(self.b_inv, self.a_inv) * y
        self.zi_q = lfilter_zi(self.b_q, self.a_q) * (v - u)
        self.applied: deque[float] = deque([u] * self.d, maxlen=self.d)
        self.last_command = u
        self.started = True

    def stroke(self, k: int, y: float, u_measured: float) -> None:
        if not self.started:
            self.start(y, u_measured)
        # d̂ = Q·(G̃⁻¹ y − u[k−d])
        v, self.zi_inv = lfilter(self.b_inv, self.a_inv, [y], zi=self.zi_inv)
        u_d = self.applied[0]
        dhat, self.zi_q = lfilter(self.b_q, self.a_q, [v[0] - u_d], zi=self.zi_q)
        self.applied.append(u_measured)
        # c = G̃⁻¹ r, r the request for stroke k + d + 1
        r = self.requests.pop((k + self.horizon) % WRAP, None)
        if r is None:
            r = self.last_reference if self.last_reference is not None else y
        self.last_reference = r
        for old in [t for t in self.requests if (t - k) % WRAP > WRAP // 2]:
            del self.requests[old]
        c, self.zi_ff = lfilter(self.b_inv, self.a_inv, [r], zi=self.zi_ff)
        # u = c − d̂, range and rate limited
        lo = max(self.air_min, self.last_command - self.rate_max)
        hi = min(self.air_max, self.last_command + self.rate_max)
        if lo > hi:
            lo, hi = self.air_min, self.air_max
        u = min(max(float(c[0] - dhat[0]), lo), hi)
        self.last_command = u
        self.commands.append(u)
        data = bytearray(
            self.db.encode_message(
                "ThrottleAirCommand",
                {
                    "Crc": 0,
                    "Counter": self.counter,
                    "Mode": 0,
                    "TargetStroke": (k + 1) % WRAP,
                    "AirMassCommand": u,
                },
            )
        )
        e2e.p01.e2e_p01_protect(data, self.data_ids[self.ids["ThrottleAirCommand"]],
                                increment_counter=False)  # fmt: skip
        self.counter = (self.counter + 1) % 15
        self.bus.send(
            can.Message(
                arbitration_id=self.ids["ThrottleAirCommand"], is_extended_id=False, data=data
            )
        )


def from_config(cfg: Any, bus: Any, dbc: str) -> PeerEcu:
    """The peer with the coefficients and limits of an ECU configuration."""
    nominal = cfg.nominal.dem()
    inv = nominal.inverse_tf()
    q = cfg.observer.q()
    a = cfg.actuator
    return PeerEcu(
        bus,
        dbc,
        (list(map(float, inv.num)), list(map(float, inv.den))),
        (list(map(float, q.num)), list(map(float, q.den))),
        nominal.d,
        cfg.preview_horizon,
        a.air_min_mg,
        a.air_max_mg,
        a.rate_max_mg,
    )
