"""The ECU's work per stroke, against the straightforward python-can loop, and the node's
figures on the bus (``make bench``; ``python benchmarks/bench_ecu.py``).

"Work per stroke" is the time from the receipt of the frame that completes stroke k to the
moment ``ThrottleAirCommand(k+1)`` is handed to ``send`` (``perf_counter_ns``). Measured:

* ``inproc_*`` — recorded frames (a lockstep ``hil bench`` log: plant and TCU frames) fed to
  :class:`ecu.node.EcuApplication` and, in the same run, to the peer of
  ``benchmarks/peer_loop.py`` (cantools, autosar-e2e, ``scipy.signal.lfilter`` per sample);
  both under the same harness (a send that only takes the time, the heap frozen after
  start-up and collections in slack time, as ``ecu run`` does), repeated, the repeats
  interleaved; per percentile the least of the repeats (the least noisy on a shared
  machine) and the peer/ECU ratios of those. The peer must compute the ECU's commands
  (``peer_max_command_diff_mg``, checked against ``PEER_TOLERANCE_MG``).
* ``lockstep_*`` — ``hil bench`` on python-can's ``virtual`` bus, lockstep: the ECU's
  latency (p50/p99/p99.9/max from the runner's histogram) and ``strokes_per_s``; as
  ``hil bench`` runs (``lockstep_target_``) and with the collector frozen and off during
  the run (``lockstep_gcoff_``, what the node hygiene of ``ecu run`` gives the in-process
  bench), each repeated and taken as the in-process figures are (the least per
  percentile, the most strokes per second; ``*_max_us_worst`` the max of the worst
  repeat); ``lockstep_`` alone is the recording run.
* ``transport_*`` — the floor of the lockstep run: every frame of the recorded run sent
  once on python-can's ``virtual`` bus by its sender (plant, TCU or ECU) and received by
  the two other nodes, nothing else done: the frames as python-can reads them from the log
  (``transport_``), and as the codec makes them (``transport_busmessage_``, whose copies
  cost a quarter); repeated between the ``lockstep_target`` repeats, the most strokes per
  second of the repeats. ``lockstep_over_transport_ratio`` is
  ``lockstep_target_strokes_per_s`` over the first; ``in_process_interface_local`` says
  whether the bench ran on :mod:`ecu.node.localbus` (1) or on ``virtual`` (0).
* ``realtime_*`` — the same bench paced in real time at ``REALTIME_RPM``: deadline misses.
* ``floor_*`` — a reference for the machine's own jitter: a fixed loop of integer
  arithmetic as long as the ECU's in-process p50, timed as often as the lockstep run and in
  the same way (heap frozen, collector off). Its p99/max are what code of that length shows
  on this machine when it stays in the core's caches, as the loop does and the ECU does not:
  a best case, not a bound on the ECU's tail.
* ``simulate_strokes_per_s`` — ``hil simulate`` (no bus).
* ``startup_*`` — ``ecu run`` as a process on ``udp_multicast`` inside a private network
  namespace (``unshare -n``, loopback only): until ``ready`` and until its first command.

Sizes: ``ECU_DOB_BENCH_STROKES`` (recorded run, in-process and simulate; default 10⁵),
``ECU_DOB_BENCH_TARGET_STROKES`` (the lockstep run of the targets; 2·10⁴),
``ECU_DOB_BENCH_RT_STROKES`` (real time; default 10⁵ = 6¼ min at 8000 rpm, 0 skips it),
``ECU_DOB_BENCH_REPEATS`` (3). The JSON goes to ``out/bench_ecu.json``
(``ECU_DOB_BENCH_JSON``), the table to stdout.
"""

from __future__ import annotations

import gc
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
try:
    import ecu  # noqa: F401
except ModuleNotFoundError:  # run as a plain script from a checkout without installing
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import can  # noqa: E402  (after the path set-up above)
import peer_loop  # noqa: E402

from ecu.bus.codec import DEFAULT_DBC_PATH, FrameCodec  # noqa: E402
from ecu.bus.frames import (  # noqa: E402
    EcuStatus,
    EngineAir,
    EngineTorque,
    IgnitionCommand,
    ThrottleAirCommand,
    TorqueRequest,
)
from ecu.bus.message import BusMessage  # noqa: E402
from ecu.node import EcuApplication  # noqa: E402
from ecu.node.latency import LatencyHistogram  # noqa: E402
from ecu.node.localbus import INTERFACE as LOCAL_INTERFACE  # noqa: E402
from ecu.node.localbus import in_process_interface  # noqa: E402
from ecu.node.runner import NodeStats, collect_in_slack, send_all  # noqa: E402

PEER_TOLERANCE_MG = 1e-6
"""Largest difference between the peer's and the ECU's command on the nominal plant, mg."""

REALTIME_RPM = 8000.0
"""Engine speed of the real-time run: a stroke of 3.75 ms (four cylinders)."""

TARGETS = {
    "inproc_p50_ratio": 2.0,
    "inproc_p99_ratio": 2.0,
    "inproc_p999_us": 150.0,
    "lockstep_over_transport_ratio": 0.5,
    "realtime_deadline_misses": 0.0,
}
"""Issue 23's targets: upper bounds for the latencies and misses, lower bounds otherwise."""


def _env_int(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


class _TimingBus:
    """A bus whose ``send`` only notes when the command was handed to it."""

    def __init__(self, command_id: int) -> None:
        self.command_id = command_id
        self.t_ns = 0
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.command_id:
            self.t_ns = time.perf_counter_ns()
            self.sent += 1


def _figures(prefix: str, h: LatencyHistogram) -> dict[str, float]:
    out = {f"{prefix}_strokes": float(h.count)}
    for q, name in ((50, "p50"), (99, "p99"), (99.9, "p999")):
        v = h.percentile(q)
        out[f"{prefix}_{name}_us"] = v / 1e3 if v is not None else float("nan")
    out[f"{prefix}_max_us"] = (h.max_ns or 0) / 1e3
    return out


# -- recorded frames, in process ----------------------------------------------------------------
def record(cfg: Any, strokes: int, path: Path) -> dict[str, float]:
    """A lockstep bench run with its log (the frames the in-process runs are fed); its own
    figures are the ``lockstep_`` ones."""
    return lockstep(cfg, strokes, "lockstep", log=path)


def _frames(path: Path, codec: FrameCodec) -> list[can.Message]:
    own = {codec.frame_id(ThrottleAirCommand), codec.frame_id(EcuStatus)}
    return [m for m in can.LogReader(str(path)) if m.arbitration_id not in own]


@contextmanager
def _quiet_heap(quiet: bool = True) -> Iterator[None]:
    """The heap hygiene of ``ecu run`` around a measurement (nothing when not ``quiet``):
    one collection, the survivors frozen, the collector off; undone on the way out."""
    if not quiet:
        yield
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def run_ecu(cfg: Any, frames: Sequence[can.Message]) -> tuple[LatencyHistogram, list[float]]:
    """The ECU application on the frames: latency histogram and the command of each stroke."""
    app = EcuApplication(cfg, FrameCodec(), keep_log=False)
    command_id = app.codec.frame_id(ThrottleAirCommand)
    stats = NodeStats()
    bus: Any = _TimingBus(command_id)
    commands: list[float] = []
    on_message = app.on_message
    perf_ns = time.perf_counter_ns
    with _quiet_heap():
        for msg in frames:
            step = on_message(msg, perf_ns())
            if step.frames:
                send_all(bus, step.frames, stats, measured_id=command_id)
                commands.extend(o.air_command for o in step.outputs)
                collect_in_slack(stats)
    return stats.latency, commands


def run_peer(cfg: Any, frames: Sequence[can.Message]) -> tuple[LatencyHistogram, list[float]]:
    """The peer loop on the same frames, under the same harness."""
    command_id = FrameCodec().frame_id(ThrottleAirCommand)
    bus = _TimingBus(command_id)
    peer = peer_loop.from_config(cfg, bus, str(DEFAULT_DBC_PATH))
    hist = LatencyHistogram()
    stats = NodeStats()
    handle = peer.on_message_received
    perf_ns = time.perf_counter_ns
    with _quiet_heap():
        for msg in frames:
            sent = bus.sent
            t0 = perf_ns()
            handle(msg)
            if bus.sent != sent:
                hist.add(bus.t_ns - t0)
                collect_in_slack(stats)
    return hist, peer.commands


def _keep_least(best: dict[str, float], figures: dict[str, float]) -> None:
    """Per figure the least of the repeats so far (the least noisy on a shared machine)."""
    for k, v in figures.items():
        best[k] = min(best.get(k, v), v)


def inprocess(cfg: Any, path: Path, repeats: int) -> dict[str, float]:
    """ECU and peer on the recorded frames, ``repeats`` times each, interleaved."""
    frames = _frames(path, FrameCodec())
    best: dict[str, float] = {}
    diff = 0.0
    for _ in range(repeats):
        for who, fn in (("inproc", run_ecu), ("peer", run_peer)):
            hist, commands = fn(cfg, frames)
            _keep_least(best, _figures(who, hist))
            if who == "inproc":
                ecu_commands = commands
            else:
                n = min(len(commands), len(ecu_commands))
                pairs = zip(commands[:n], ecu_commands[:n], strict=True)
                diff = max(diff, *(abs(a - b) for a, b in pairs)) if n else math.inf
                best["peer_commands_compared"] = float(n)
                best["peer_commands_missing"] = float(abs(len(commands) - len(ecu_commands)))
    best["peer_max_command_diff_mg"] = diff
    best["peer_matches_ecu"] = float(
        diff <= PEER_TOLERANCE_MG and best["peer_commands_compared"] > 0
    )
    for q in ("p50", "p99", "p999", "max"):
        best[f"inproc_{q}_ratio"] = best[f"peer_{q}_us"] / best[f"inproc_{q}_us"]
    return best


# -- on the virtual bus --------------------------------------------------------------------------
def lockstep(
    cfg: Any,
    strokes: int,
    prefix: str,
    *,
    log: Path | None = None,
    gc_off: bool = False,
    overrides: Sequence[str] = (),
) -> dict[str, float]:
    """``hil bench`` in this process, with the ECU's latency histogram."""
    from hil.bench import run_in_process
    from hil.config import load_config

    if overrides:
        cfg = load_config(overrides=overrides)
    with _quiet_heap(gc_off):
        run = run_in_process(cfg, strokes, log, series=False)
    rep = run.report
    assert run.latency is not None
    out = _figures(prefix, run.latency)
    out[f"{prefix}_strokes_per_s"] = float(rep.strokes_per_s or 0.0)
    out[f"{prefix}_deadline_misses"] = float(rep.deadline_misses)
    out[f"{prefix}_late_commands"] = float(rep.late_commands)
    out[f"{prefix}_observer_active"] = float(rep.modes.get("OBSERVER_ACTIVE", 0))
    return out


_Sent = tuple[int, int, bool, int, bytes]
"""A frame of the run: (sender: 0 plant, 1 TCU, 2 ECU; arbitration id, extended, dlc, data)."""

TRANSPORT_CHUNK = 5000
"""Frames made at a time for the transport floor (untimed), then sent (timed): fresh frames,
as a bench sends them, not a log's worth of frames long out of the caches."""


def _transport_plan(path: Path, strokes: int) -> list[_Sent]:
    """The frames of the first ``strokes`` strokes of a recorded lockstep run."""
    codec = FrameCodec()
    sender = {codec.frame_id(f): 0 for f in (EngineTorque, EngineAir)}
    sender[codec.frame_id(TorqueRequest)] = 1
    sender.update({codec.frame_id(f): 2 for f in (ThrottleAirCommand, EcuStatus, IgnitionCommand)})
    torque_id = codec.frame_id(EngineTorque)
    plan: list[_Sent] = []
    events = 0
    for m in can.LogReader(str(path)):
        if m.arbitration_id == torque_id:
            events += 1
            if events > strokes:
                break
        plan.append(
            (sender[m.arbitration_id], m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data))
        )
    return plan


def transport_floor(plan: Sequence[_Sent], strokes: int, message: type[can.Message]) -> float:
    """Strokes per second of the transport alone: each frame of ``plan``, a ``message``
    (python-can's ``can.Message`` as a log reads it back, or the codec's ``BusMessage``),
    sent once on the virtual bus by its sender's bus and received by the two other nodes'
    buses (as ``hil bench`` runs: the collector on)."""
    channel = f"ecu-dob-transport-floor-{os.getpid()}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    others = [[b for b in buses if b is not bus] for bus in buses]
    elapsed = 0.0
    try:
        for i in range(0, len(plan), TRANSPORT_CHUNK):
            steps = [
                (buses[s], message(arbitration_id=a, is_extended_id=e, dlc=n, data=bytearray(d)),
                 others[s])
                for s, a, e, n, d in plan[i : i + TRANSPORT_CHUNK]
            ]  # fmt: skip
            t0 = time.perf_counter()
            for bus, msg, receivers in steps:
                bus.send(msg)
                for rx in receivers:
                    rx.recv(timeout=0.0)
            elapsed += time.perf_counter() - t0
    finally:
        for b in buses:
            b.shutdown()
    return strokes / elapsed


def lockstep_against_transport(cfg: Any, log: Path, strokes: int, repeats: int) -> dict[str, float]:
    """``lockstep_target`` (``hil bench`` as it runs) and the transport floor of the same
    strokes, repeated in turn, each taken as :func:`lockstep_repeated` takes them; their
    ratio. The floor is of python-can's own frames (``transport_``) and of the codec's
    (``transport_busmessage_``, whose copies are cheaper)."""
    plan = _transport_plan(log, strokes)
    floor = {"plain": 0.0, "ours": 0.0}

    def floors() -> None:
        floor["plain"] = max(floor["plain"], transport_floor(plan, strokes, can.Message))
        floor["ours"] = max(floor["ours"], transport_floor(plan, strokes, BusMessage))

    best = lockstep_repeated(cfg, strokes, "lockstep_target", repeats, between=floors)
    best["transport_frames"] = float(len(plan))
    best["transport_strokes_per_s"] = floor["plain"]
    best["transport_busmessage_strokes_per_s"] = floor["ours"]
    rate = best["lockstep_target_strokes_per_s"]
    best["lockstep_over_transport_ratio"] = rate / floor["plain"]
    best["lockstep_over_transport_busmessage_ratio"] = rate / floor["ours"]
    best["in_process_interface_local"] = float(in_process_interface() == LOCAL_INTERFACE)
    return best


def _fixed_work(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def machine_floor(samples: int, length_us: float) -> dict[str, float]:
    """The latency figures of a fixed workload of ``length_us``, ``samples`` times, under
    the lockstep run's harness (heap frozen, collector off): the loop's length is found
    first, scaled twice from the median of 201 timed calls."""
    perf_ns = time.perf_counter_ns
    hist = LatencyHistogram()
    n = 100
    with _quiet_heap():
        for _ in range(2):
            times = []
            for _ in range(201):
                t = perf_ns()
                _fixed_work(n)
                times.append(perf_ns() - t)
            n = max(1, round(n * length_us * 1e3 / max(1, sorted(times)[100])))
        for _ in range(samples):
            t = perf_ns()
            _fixed_work(n)
            hist.add(perf_ns() - t)
    out = _figures("floor", hist)
    p50 = out["floor_p50_us"]
    out["floor_p99_over_p50"] = out["floor_p99_us"] / p50
    out["floor_max_over_p50"] = out["floor_max_us"] / p50
    return out


def lockstep_repeated(
    cfg: Any,
    strokes: int,
    prefix: str,
    repeats: int,
    *,
    gc_off: bool = False,
    between: Callable[[], object] | None = None,
) -> dict[str, float]:
    """:func:`lockstep` ``repeats`` times, taken as the in-process figures are: per latency
    figure the least of the repeats (:func:`_keep_least`), of everything else the most
    (strokes per second: the least disturbed run; deadline misses and late commands: the
    worst), of the strokes in observer mode the fewest; and the max of the worst repeat
    (``{prefix}_max_us_worst``). ``between`` runs after each repeat (interleaved figures)."""
    best: dict[str, float] = {}
    worst_max = 0.0
    for _ in range(repeats):
        got = lockstep(cfg, strokes, prefix, gc_off=gc_off)
        if between is not None:
            between()
        worst_max = max(worst_max, got[f"{prefix}_max_us"])
        least = {k: v for k, v in got.items() if k.endswith(("_us", "_observer_active"))}
        _keep_least(best, least)
        for k, v in got.items():
            if k not in least:
                best[k] = max(best.get(k, v), v)
    best[f"{prefix}_max_us_worst"] = worst_max
    best[f"{prefix}_repeats"] = float(repeats)
    return best


def simulate_speed(cfg: Any, strokes: int) -> dict[str, float]:
    """``hil simulate``: strokes per second of the closed loop without a bus."""
    from hil.simulation import simulate

    t0 = time.perf_counter()
    simulate(cfg, strokes)
    dt = time.perf_counter() - t0
    return {"simulate_strokes": float(strokes), "simulate_strokes_per_s": strokes / dt}


# -- start-up --------------------------------------------------------------------------------------
_STARTUP_CHILD = r"""
import json, subprocess, sys, time
import can
from ecu.bus.codec import FrameCodec
from ecu.bus.frames import EngineAir, EngineTorque, ThrottleAirCommand, TorqueRequest
ecu, channel, runs = sys.argv[1], sys.argv[2], int(sys.argv[3])
bus = can.Bus(interface="udp_multicast", channel=channel)
codec = FrameCodec()
cmd_id = codec.frame_id(ThrottleAirCommand)
out = []
for run in range(runs):
    t0 = time.perf_counter()
    p = subprocess.Popen([ecu, "run", "-i", "udp_multicast", "-c", channel, "--strokes", "1",
                          "--idle-timeout", "30"], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True)
    assert p.stdout.readline().strip() == "ready"
    t_ready = time.perf_counter()
    k, t_cmd = 10 * run, None
    while t_cmd is None and time.perf_counter() - t0 < 60:
        frames = (TorqueRequest(k + 3, 100.0), EngineTorque(k, 100.0, 1),
                  EngineAir(k, 250.0, 1500.0))
        for f in frames:
            bus.send(codec.pack(f))
        t_end = time.perf_counter() + 0.005
        while (left := t_end - time.perf_counter()) > 0:
            m = bus.recv(timeout=left)
            if m is not None and m.arbitration_id == cmd_id:
                t_cmd = time.perf_counter()
                break
        k += 1
    p.wait(timeout=30)
    out.append({"ready_s": t_ready - t0, "first_command_s": (t_cmd or float("nan")) - t0})
bus.shutdown()
print(json.dumps(out))
"""


def startup(runs: int = 3) -> dict[str, float]:
    """``ecu run`` from its start to ``ready`` and to its first command, s (median of
    ``runs``), in a private network namespace; NaN where ``unshare -n`` is not permitted."""
    nan = {"startup_ready_s": float("nan"), "startup_first_command_s": float("nan")}
    if shutil.which("unshare") is None:
        return nan
    ecu_bin = Path(sys.executable).parent / "ecu"
    with tempfile.TemporaryDirectory() as tmp:
        child = Path(tmp) / "startup.py"
        child.write_text(_STARTUP_CHILD)
        script = (
            "set -e; ip link set lo up; ip route add 224.0.0.0/4 dev lo; "
            f"{sys.executable} {child} {ecu_bin} 239.74.163.9 {runs}"
        )
        r = subprocess.run(
            ["unshare", "-n", "bash", "-c", script],
            capture_output=True, text=True, timeout=600, check=False, cwd=ROOT,
        )  # fmt: skip
    if r.returncode != 0:
        print(f"startup: skipped ({r.stderr.strip().splitlines()[-1:]})", file=sys.stderr)
        return nan
    res = json.loads(r.stdout.strip().splitlines()[-1])
    med = len(res) // 2
    return {
        "startup_ready_s": sorted(x["ready_s"] for x in res)[med],
        "startup_first_command_s": sorted(x["first_command_s"] for x in res)[med],
    }


# -- all of it ----------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    """Where the figures came from."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "cpu": model or platform.processor(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "load_average_1_5_15": list(load),
    }


def run() -> dict[str, float]:
    """Every figure (see the module docstring); also written as JSON and printed as a table."""
    from hil.config import load_config

    n = _env_int("ECU_DOB_BENCH_STROKES", 100_000)
    n_target = _env_int("ECU_DOB_BENCH_TARGET_STROKES", 20_000)
    n_rt = _env_int("ECU_DOB_BENCH_RT_STROKES", 100_000)
    repeats = _env_int("ECU_DOB_BENCH_REPEATS", 3)
    cfg = load_config()
    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="ecu-dob-bench-") as tmp:
        log = Path(tmp) / "lockstep.log"
        res.update(record(cfg, n, log))
        res.update(inprocess(cfg, log, repeats))
        res.update(lockstep_repeated(cfg, n_target, "lockstep_gcoff", repeats, gc_off=True))
        res.update(lockstep_against_transport(cfg, log, n_target, repeats))
    res.update(machine_floor(n_target, res["inproc_p50_us"]))
    res.update(simulate_speed(cfg, n))
    if n_rt > 0:
        rt = ["plant.pacing=realtime", f"plant.rpm={REALTIME_RPM}"]
        res.update(lockstep(cfg, n_rt, "realtime", gc_off=True, overrides=rt))
    res.update(startup())
    met = {}
    for key, bound in TARGETS.items():
        if key in res:
            lower_is_better = key.endswith("_us") or key.endswith("misses")
            met[key] = res[key] <= bound if lower_is_better else res[key] >= bound
    doc = {"figures": res, "targets": TARGETS, "met": met, "machine": machine()}
    path = Path(os.environ.get("ECU_DOB_BENCH_JSON", ROOT / "out" / "bench_ecu.json"))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(table(res, met))
    return res


def table(res: dict[str, float], met: dict[str, bool]) -> str:
    """The ECU against the peer, and the node's figures, as a Markdown table."""

    def f(key: str, fmt: str = "{:.1f}") -> str:
        v = res.get(key)
        return "–" if v is None else fmt.format(v)

    rows = [
        "| work per stroke, µs | p50 | p99 | p99.9 | max |",
        "|---|---|---|---|---|",
    ]
    for label, p in (
        ("ECU, recorded frames in process", "inproc"),
        ("peer loop, same frames", "peer"),
        ("ECU on the virtual bus, lockstep (hil bench as is)", "lockstep_target"),
        ("ECU on the virtual bus, lockstep, gc frozen/off", "lockstep_gcoff"),
        ("ECU on the virtual bus, real time 8000 rpm", "realtime"),
        ("reference: fixed arithmetic as long as the ECU's in-process p50", "floor"),
    ):
        rows.append(
            f"| {label} | {f(p + '_p50_us')} | {f(p + '_p99_us')} | {f(p + '_p999_us')} "
            f"| {f(p + '_max_us')} |"
        )
    rows.append(
        f"| peer / ECU | {f('inproc_p50_ratio', '{:.2f}×')} | {f('inproc_p99_ratio', '{:.2f}×')} "
        f"| {f('inproc_p999_ratio', '{:.2f}×')} | {f('inproc_max_ratio', '{:.2f}×')} |"
    )
    rows += [
        "",
        f"lockstep strokes/s {f('lockstep_target_strokes_per_s', '{:.0f}')} "
        f"= {f('lockstep_over_transport_ratio', '{:.2f}')}× the transport floor "
        f"{f('transport_strokes_per_s', '{:.0f}')} "
        f"(gc off {f('lockstep_gcoff_strokes_per_s', '{:.0f}')}); lockstep max of the worst "
        f"of {f('lockstep_target_repeats', '{:.0f}')} repeats "
        f"{f('lockstep_target_max_us_worst', '{:.0f}')} µs "
        f"(gc off {f('lockstep_gcoff_max_us_worst', '{:.0f}')} µs); "
        f"hil simulate strokes/s {f('simulate_strokes_per_s', '{:.0f}')}; "
        f"real-time deadline misses {f('realtime_deadline_misses', '{:.0f}')} "
        f"of {f('realtime_strokes', '{:.0f}')}; "
        f"ecu run start-up: ready {f('startup_ready_s', '{:.2f}')} s, first command "
        f"{f('startup_first_command_s', '{:.2f}')} s; peer = ECU within "
        f"{f('peer_max_command_diff_mg', '{:.1e}')} mg",
        "targets met: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in met.items()),
    ]
    return "\n".join(rows)


if __name__ == "__main__":
    run()
