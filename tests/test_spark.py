"""The torque structure: a fast ignition path beside the observer's air path (paper §4.2).

The targets of the tracker's issue on the default gear shift (plant K 0.8, η 0.35 against
the nominal K 0.5, η 0.4): with the ignition path the peak error is at most a third and the
rms error at most half of the air path's alone, in ``hil simulate`` and ``hil bench``
(in-process virtual bus and three processes on a socket bus); on the nonlinear plant the
peak error at least halves. The figures are recomputed here from the series (the report is
not its own oracle), and with ``spark.enabled = false`` nothing changes.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import e2e
import numpy as np
import pytest

from ecu.bus.codec import DecodeStatus, FrameCodec
from ecu.bus.frames import IgnitionCommand, ThrottleAirCommand
from ecu.bus.matrix import MappedCodec, load_matrix_mapping
from ecu.config import load_config as load_ecu_config
from ecu.control import Mode, TorqueController
from ecu.control.spark import IgnitionPath
from ecu.control.split import air_bandwidth, fig2_profile, torque_split_response
from ecu.errors import ConfigError
from ecu.node import EcuApplication
from hil import replay as rp
from hil.bench import run_bench
from hil.cli import main as hil_main
from hil.config import load_config
from hil.nodes import PlantApplication
from hil.plants import DemPlant, MvemPlant
from hil.plants.sensors import SensorParams
from hil.scenarios import reference_profile
from hil.simulation import SimulationResult, run_loop, simulate
from tests.conftest import needs_netns

ROOT = Path(__file__).resolve().parents[1]
REAL = sorted((ROOT / "tests" / "data" / "real").glob("*.csv"))
ME7 = ROOT / "configs" / "me7-audi-2.7t.toml"
SPARK = ["spark.enabled=true"]
STROKES = 1200  # the default gear shift of `make demo`: four shifts after the settling


def _errors(reference: np.ndarray, torque: np.ndarray, settle: int) -> tuple[float, float]:
    e = (torque - reference)[settle:]
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2)))


@pytest.fixture(scope="module")
def dem_sim() -> SimulationResult:
    return simulate(load_config(None, SPARK), STROKES)


@pytest.fixture(scope="module")
def mvem_sim() -> SimulationResult:
    return simulate(load_config(None, [*SPARK, "plant.kind=mvem"]), STROKES)


# -------------------------------------------------------------------- the targets
def test_simulate_meets_the_targets_on_the_default_gear_shift(dem_sim: SimulationResult):
    m = dem_sim.report
    settle = m.settle_strokes
    ref = dem_sim.with_observer.reference
    peak, rms = _errors(ref, dem_sim.with_observer.torque, settle)
    # the air-only figures are those of the same run with spark.enabled = false
    plain = simulate(load_config(), STROKES).report
    assert dem_sim.air_only is not None
    peak_air, rms_air = _errors(ref, dem_sim.air_only.torque, settle)
    assert (peak_air, rms_air) == pytest.approx((plain.peak_error, plain.rms_error), abs=1e-12)
    assert (m.peak_error, m.rms_error) == pytest.approx((peak, rms), abs=1e-12)
    assert (m.peak_error_air_only, m.rms_error_air_only) == pytest.approx((peak_air, rms_air))
    assert peak <= peak_air / 3.0  # measured 4.57 against 21.71 N·m
    assert rms <= rms_air / 2.0  # measured 0.99 against 4.86 N·m
    # the costs, recomputed from the series: torque burnt for nothing over the work done
    eta = dem_sim.with_observer.spark_efficiency
    assert eta is not None and eta.min() >= 0.6 - 1e-12 and eta.max() <= 1.0
    y = dem_sim.with_observer.torque[settle:]
    e = eta[settle:]
    lost = np.sum(y / e - y)
    assert m.fuel_penalty_percent == pytest.approx(100 * lost / np.sum(y), rel=1e-9)
    assert 0.0 < m.fuel_penalty_percent < 5.0  # measured 2.93 %
    assert m.spark_limited_strokes == int(np.count_nonzero(e <= 0.6 + 1e-9))


def test_the_nonlinear_plant_halves_the_peak_error(mvem_sim: SimulationResult):
    m = mvem_sim.report
    assert mvem_sim.air_only is not None
    ref = mvem_sim.with_observer.reference
    peak, rms = _errors(ref, mvem_sim.with_observer.torque, m.settle_strokes)
    peak_air, rms_air = _errors(ref, mvem_sim.air_only.torque, m.settle_strokes)
    assert peak <= peak_air / 2.0  # measured 3.98 against 21.40 N·m
    assert rms < rms_air  # 1.15 against 3.69 N·m
    assert m.peak_error == pytest.approx(peak) and m.peak_error_air_only == pytest.approx(peak_air)


def test_bench_on_the_virtual_bus_meets_the_targets():
    cfg = load_config(None, SPARK)
    run = run_bench(cfg, STROKES)
    m = run.report
    peak, rms = _errors(run.reference, run.torque, cfg.scenario.settle_strokes)
    assert (m.peak_error, m.rms_error) == pytest.approx((peak, rms), abs=1e-9)
    assert m.rms_error_air_only is not None and m.peak_error_air_only is not None
    assert peak <= m.peak_error_air_only / 3.0 and rms <= m.rms_error_air_only / 2.0
    # the air-only figures are the offline run with spark.enabled = false
    plain = simulate(load_config(), STROKES).report
    assert m.rms_error_air_only == pytest.approx(plain.rms_error, abs=1e-12)
    # the bench is the simulation up to CAN resolution (η_sp travels in steps of 1e-4)
    assert m.max_deviation_from_simulate is not None and m.max_deviation_from_simulate < 0.05
    assert m.deadline_misses == 0 and m.final_mode == "OBSERVER_ACTIVE"
    assert m.frames_sent["IgnitionCommand"] == STROKES
    plant = run.nodes["plant"]
    assert plant.to_json()["ignition_missing"] == 0
    assert m.fuel_penalty_percent is not None and 0.0 < m.fuel_penalty_percent < 5.0
    assert m.spark_limited_strokes == 0


def test_bench_on_the_nonlinear_plant_halves_the_peak_error():
    cfg = load_config(None, [*SPARK, "plant.kind=mvem"])
    run = run_bench(cfg, 600)  # two gear shifts
    m = run.report
    assert m.peak_error_air_only is not None
    assert m.peak_error <= m.peak_error_air_only / 2.0
    assert m.max_deviation_from_simulate is not None and m.max_deviation_from_simulate < 0.05


@needs_netns
def test_three_processes_meet_the_targets(tmp_path: Path):
    """ECU, TCU and plant as processes on udp_multicast inside a network namespace of this
    test (loopback only), as on the VM's vcan0: the ignition command crosses a real socket."""
    out = tmp_path / "bench.json"
    hil = Path(sys.executable).parent / "hil"
    script = (
        "set -e; ip link set lo up; ip route add 224.0.0.0/4 dev lo; "
        f"{hil} bench --strokes 600 --set bus.interface=udp_multicast "
        "--set bus.channel=239.74.163.3 --set tcu.lead_strokes=30 --set spark.enabled=true "
        f"--json {out}"
    )
    r = subprocess.run(
        ["unshare", "-n", "bash", "-c", script],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(out.read_text())
    assert set(m["processes"]) == {"ecu", "plant", "tcu"}
    assert m["deadline_misses"] == 0
    assert m["peak_error"] <= m["peak_error_air_only"] / 3.0
    assert m["rms_error"] <= m["rms_error_air_only"] / 2.0
    assert m["frames_received"]["plant"]["IgnitionCommand"] == 600
    assert m["max_deviation_from_simulate"] < 0.05
    assert {"fuel_penalty_percent", "spark_limited_strokes"} <= set(m)


# -------------------------------------------------------------------- unchanged when off
SIMULATE_KEYS = {
    "scenario", "strokes", "settle_strokes", "rms_error", "peak_error",
    "rms_error_feedforward_only", "peak_error_feedforward_only", "error_ratio",
    "rms_reference", "limited_strokes", "max_abs_disturbance_mg", "preview", "loop_delay",
    "units",
}  # fmt: skip
NEW_KEYS = {
    "rms_error_air_only", "peak_error_air_only", "fuel_penalty_percent", "spark_limited_strokes"
}  # fmt: skip


def test_without_the_ignition_path_nothing_changes(dem_sim: SimulationResult):
    cfg = load_config()
    assert not cfg.spark.enabled
    off = simulate(cfg, STROKES)
    assert set(off.report.to_json()) == SIMULATE_KEYS
    assert set(dem_sim.report.to_json()) == SIMULATE_KEYS | NEW_KEYS
    assert off.air_only is None and off.with_observer.spark_efficiency is None
    # the README's figures of the air path (make demo)
    assert off.report.rms_error == pytest.approx(4.856, abs=5e-4)
    assert off.report.peak_error == pytest.approx(21.709, abs=5e-4)
    # the controller without an ignition path is the one of before: its outputs say so
    ctrl = TorqueController.from_config(cfg)
    ctrl.reset(100.0, 300.0)
    out = ctrl.step(0, 100.0, 90.0, air=300.0)
    assert ctrl.spark is None and out.spark_stroke == -1 and out.spark_efficiency == 1.0
    assert out.air_reference == 90.0
    run = run_bench(cfg, 300)
    assert "IgnitionCommand" not in run.report.frames_sent
    assert not NEW_KEYS & set(run.report.to_json())
    assert "ignition_missing" not in run.nodes["plant"].to_json()


def test_configuration_is_checked_at_load_time():
    with pytest.raises(ConfigError, match=r"spark\.delay"):
        load_config(None, [*SPARK, "spark.delay=3"])  # nominal.d = 2
    with pytest.raises(ConfigError, match=r"spark\.efficiency_min"):
        load_config(None, ["spark.efficiency_min=0.05"])
    assert load_ecu_config(None, ["spark.delay=2"]).spark.delay == 2


# -------------------------------------------------------------------- the plant
def test_dem_spark_efficiency_scales_one_combustion_only():
    p = load_config().plant.dem()
    a, b = DemPlant(p), DemPlant(p)
    for plant in (a, b):
        plant.reset_steady(300.0)
    air = [300.0, 250.0, 200.0, 260.0, 240.0, 230.0]
    for i, u in enumerate(air):
        if i == 2:
            a.set_spark_efficiency(0.7)
            assert a.peek_torque() == pytest.approx(0.7 * b.peek_torque(), rel=1e-15)
        ta, tb = a.step(u).torque, b.step(u).torque
        # T = H_u·η_i·η_sp·m_f/(4π/n) on that combustion; no state: the others are equal
        assert ta == pytest.approx(tb * (0.7 if i == 2 else 1.0), rel=1e-15)
    with pytest.raises(ValueError):
        a.set_spark_efficiency(0.0)


def test_mvem_drives_the_spark_retard_through_its_torque_ignition_curve():
    over = {"sensors": SensorParams.ideal().model_dump(), "load": {"kind": "fixed"}}
    a, b = MvemPlant(**over), MvemPlant(**over)
    c = a.params.combustion
    base = a.spark_advance_deg
    a.set_spark_efficiency(0.8)
    b_torque = b.step(150.0)
    a.step(150.0)
    ratio = a.last_true_torque / b.last_true_torque
    assert ratio == pytest.approx(0.8, rel=1e-12)
    # η_θ = 1 − c_θ(θ − θ_MBT)² from MBT: Δθ = √(0.2/c_θ) = 22.4° of retard
    assert a.last_spark_deg == pytest.approx(c.mbt_deg - math.sqrt(0.2 / c.spark_loss_per_deg2))
    # the latest spark the ignition accepts bounds the retard
    a.set_spark_efficiency(0.2)
    a.step(150.0)
    b.step(150.0)
    assert a.last_spark_deg == pytest.approx(base - c.spark_retard_max_deg)
    eta_latest = 1.0 - c.spark_loss_per_deg2 * c.spark_retard_max_deg**2
    assert a.last_true_torque / b.last_true_torque == pytest.approx(eta_latest, rel=1e-12)
    # no manifold or film dynamics: the next combustions are those of the twin
    for _ in range(6):
        a.step(150.0)
        b.step(150.0)
        assert a.last_true_torque == pytest.approx(b.last_true_torque, rel=1e-12)
        assert a.last_spark_deg == base
    assert b_torque.torque > 0


def test_the_plant_node_applies_only_valid_fresh_ignition_commands():
    codec = FrameCodec()
    p = load_config().plant.dem()
    plant, twin = DemPlant(p), DemPlant(p)
    for x in (plant, twin):
        x.reset_steady(300.0)
    app = PlantApplication(plant, 300.0, codec)
    ecu = FrameCodec()  # the ECU's rolling counters
    factors = []
    for k in range(6):
        if k == 1:  # a valid command
            app.on_message(ecu.pack(IgnitionCommand(k, 0.8, 0)))
        if k == 2:  # a corrupted one: CRC error, base spark
            msg = ecu.pack(IgnitionCommand(k, 0.6, 0))
            msg.data[4] ^= 0x01
            app.on_message(msg)
        if k == 3:  # the same frame twice: the repeat is stale, the first stands
            msg = ecu.pack(IgnitionCommand(k, 0.9, 0))
            app.on_message(msg)
            app.on_message(msg)
        if k == 5:  # too late: for a segment that has run
            app.on_message(ecu.pack(IgnitionCommand(k - 2, 0.5, 0)))
        app.on_message(ecu.pack(ThrottleAirCommand(k, 300.0, 0)))
        app.event()
        factors.append(app.last_torque / twin.step(300.0).torque)
    assert factors == pytest.approx([1.0, 0.8, 1.0, 0.9, 1.0, 1.0], rel=1e-12)
    rep = app.report()
    assert rep.ignition_rejected == {"crc_error": 1, "stale": 1, "late": 1}
    assert rep.ignition_missing == 3  # strokes 2, 4 and 5 ran at base spark
    assert rep.spark_efficiency == pytest.approx([1.0, 0.8, 1.0, 0.9, 1.0, 1.0])
    # an efficiency below the DBC's range (a sender clamps; a corrupted ECU might not)
    msg = ecu.pack(IgnitionCommand(6, 0.5, 0))
    msg.data[4:6] = (500).to_bytes(2, "little")  # 0.05
    e2e.p01.e2e_p01_protect(msg.data, codec.data_id(IgnitionCommand.NAME), increment_counter=False)
    assert codec.decode(msg).status is DecodeStatus.OUT_OF_RANGE
    app.on_message(msg)
    app.on_message(ecu.pack(ThrottleAirCommand(6, 300.0, 0)))
    app.event()
    assert app.last_torque == pytest.approx(twin.step(300.0).torque, rel=1e-12)
    assert app.report().ignition_rejected == {
        "crc_error": 1,
        "stale": 1,
        "late": 1,
        "out_of_range": 1,
    }


def test_a_users_matrix_without_a_place_for_the_ignition_command(tmp_path: Path):
    from tests.test_foreign_matrix import DBC, MAPPING

    (tmp_path / "user.dbc").write_text(DBC)
    (tmp_path / "map.toml").write_text(MAPPING)
    mapped = MappedCodec(tmp_path / "user.dbc", load_matrix_mapping(tmp_path / "map.toml"))
    app = EcuApplication(load_ecu_config(None, SPARK), mapped)
    assert not app.ignition  # nothing to send it in: the engine stays at base spark
    assert EcuApplication(load_ecu_config(None, SPARK), FrameCodec()).ignition


# -------------------------------------------------------------------- the controller
def test_ignition_path_bookkeeping():
    path = IgnitionPath(0.6, delay=2, horizon=3)
    path.reset(100.0)
    assert path.pending == (1.0, 1.0)
    # the reference of stroke k + δ was fed horizon − δ = 1 stroke before
    assert path.target_reference(90.0) == 100.0
    assert path.target_reference(80.0) == 90.0
    assert path.decide(80.0, 100.0) == (pytest.approx(0.8), False)
    assert path.decide(30.0, 100.0) == (0.6, True)  # η_sp,min
    assert path.decide(120.0, 100.0) == (1.0, False)  # the spark never adds torque
    assert path.decide(50.0, math.nan) == (1.0, False)
    assert path.pending == (1.0, 1.0)
    assert path.measured() == 1.0


def test_an_intended_retard_is_no_disturbance_and_a_spark_mismatch_is_one():
    cfg = load_config(None, [*SPARK, "plant.K=0.5", "plant.eta=0.4"])  # plant = nominal
    ref = reference_profile(cfg.scenario, 600)
    nominal = run_loop(cfg, ref)
    assert nominal.spark_efficiency is not None and nominal.spark_efficiency.min() < 0.8
    assert np.max(np.abs(nominal.disturbance)) < 1e-6  # the retard was divided out
    assert np.max(np.abs(nominal.torque - ref)[200:]) < 1e-6  # and the split is exact

    class WeakSpark(DemPlant):
        """An engine whose spark takes away 20 % less than the ECU's η_sp says."""

        def set_spark_efficiency(self, efficiency: float) -> None:
            super().set_spark_efficiency(1.0 - 0.8 * (1.0 - efficiency))

    weak = run_loop(cfg, ref, plant=WeakSpark(cfg.plant.dem()))
    retarded = weak.spark_efficiency is not None and weak.spark_efficiency < 0.95
    assert np.max(np.abs(weak.disturbance)) > 5.0  # seen, like any other disturbance
    assert np.max(np.abs(weak.disturbance[:240])) < 1e-6  # and only once it retards
    assert np.any(retarded)


def test_every_mode_only_ever_reduces_torque():
    cfg = load_config(None, [*SPARK, "actuator.limp_air_mg=400"])  # limp gives ~130 N·m
    ctrl = TorqueController.from_config(cfg)
    ctrl.reset(100.0, 300.0)
    ref = reference_profile(cfg.scenario, 400)
    plant = DemPlant(cfg.plant.dem())
    plant.reset_steady(300.0)
    ignition: dict[int, float] = {}
    command, seen = 300.0, set()
    modes = [Mode.OBSERVER_ACTIVE, Mode.OBSERVER_HELD, Mode.FEEDFORWARD_ONLY, Mode.LIMP]
    for k in range(400):
        mode = modes[(k // 25) % 4]
        plant.set_spark_efficiency(ignition.pop(k, 1.0))
        s = plant.step(command)
        out = ctrl.step(k, s.torque, float(ref[min(k + 3, 399)]), air=s.air, mode=mode)
        assert 0.6 <= out.spark_efficiency <= 1.0
        if out.spark_efficiency < 1.0:  # cut only what the air gives beyond the request
            seen.add(out.mode)
            want = float(ref[min(k + 1, 399)])
            assert out.spark_efficiency * out.air_torque_predicted == pytest.approx(
                max(want, 0.6 * out.air_torque_predicted)
            )
        ignition[out.spark_stroke] = out.spark_efficiency
        command = out.air_command
    assert Mode.LIMP in seen  # the fixed limp air gives more than the dip asks: cut


# -------------------------------------------------------------------- the split response
def test_split_response_on_the_nominal_engine():
    cfg = load_ecu_config()
    r = torque_split_response(cfg)
    total, air, ign = (np.asarray(x) for x in (r.total_torque, r.air_torque, r.ignition_torque))
    ref = np.asarray(r.reference)
    np.testing.assert_allclose(air + ign, total, atol=1e-9)
    assert np.all(ign <= 1e-12) and np.all(air >= ref - 1e-9)
    assert r.peak_error < 1e-9  # the nominal engine: the split makes the profile exactly
    assert r.peak_error_air_only > 10.0  # the air alone cannot make the dip
    assert r.ignition_bandwidth == math.pi and r.ignition_depth == pytest.approx(40.0, rel=1e-3)
    assert r.air_bandwidth < r.paper_bandwidth  # for a dip of this depth
    # the profile is hil's gear shift (Fig. 2)
    g = load_config(None, ["scenario.period_strokes=0", "scenario.start_stroke=40"])
    np.testing.assert_allclose(fig2_profile(100.0), reference_profile(g.scenario, 166), atol=0)


def test_air_bandwidth_is_where_the_feed_forward_leaves_the_air_range():
    from ecu.lti import LinearFilter

    cfg = load_ecu_config()
    nominal = cfg.nominal.dem()
    w_air = air_bandwidth(cfg, 20.0, 80.0)
    assert 0.0 < w_air < math.pi

    def air_range(w: float) -> tuple[float, float]:
        inv = LinearFilter(nominal.inverse_tf())
        inv.reset_steady(80.0)
        k = np.arange(4000)
        c, _ = inv.filter(80.0 + 20.0 * np.sin(w * k))
        return float(c[2000:].min()), float(c[2000:].max())

    a = cfg.actuator
    lo, hi = air_range(0.97 * w_air)
    assert a.air_min_mg <= lo and hi <= a.air_max_mg
    lo, _ = air_range(1.03 * w_air)
    assert lo < a.air_min_mg


# -------------------------------------------------------------------- replay
def test_replay_divides_a_known_spark_efficiency_out():
    """A nominal engine whose ECU retards the spark: told η_sp, the observer sees nothing."""
    cfg = load_config(None, ["plant.K=0.5", "plant.eta=0.4"])
    plant = DemPlant(cfg.plant.dem())
    plant.reset_steady(250.0)
    n = 400
    rng = np.random.default_rng(3)
    air = 250.0 + np.cumsum(np.where(np.arange(n) < 10, 0.0, rng.normal(0.0, 2.0, n)))
    eta = np.where((np.arange(n) // 40) % 2 == 1, 0.7, 1.0)
    torque = np.empty(n)
    for k in range(n):
        plant.set_spark_efficiency(float(eta[k]))
        torque[k] = plant.step(float(air[k])).torque
    series = rp.StrokeSeries(
        k=np.arange(n), torque=torque, air=air, rpm=np.full(n, 1500.0), frames_rejected=0,
        supervision={}, assembly={}, valid=np.ones(n, dtype=bool), extra={"eta": eta},
    )  # fmt: skip
    told = rp.observe_log(cfg, series, spark_efficiency="eta")
    assert told.report.rms_disturbance_mg is not None and told.report.rms_disturbance_mg < 1e-6
    se = told.report.spark_efficiency
    assert se is not None and se.rms_disturbance_mg_without is not None
    assert se.rms_disturbance_mg_without > 10.0  # untold, the retard is a disturbance
    assert se.strokes_retarded == int(np.count_nonzero(eta < 1.0))
    with pytest.raises(ConfigError, match="no channel"):
        rp.observe_log(cfg, series, spark_efficiency="mifa_w/mibas_w")


@pytest.fixture(scope="module")
def real_logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """The trimmed ME7 logs imported with mifa_w among the extra channels, sampled as the
    torque is (the mean over the segment), so that mifa_w/mibas_w is the torque's ratio."""
    out = []
    d = tmp_path_factory.mktemp("real")
    for src in REAL:
        pq = d / f"{src.stem}.parquet"
        argv = ["import", str(src), "--out", str(pq)]
        argv += ["--set", 'mapping.extra.channels=["mibas_w", "mifa_w", "zwout"]']
        assert hil_main([*argv, "--set", 'mapping.extra.sample="mean"']) == 0
        out.append(pq)
    return out


def test_replay_of_the_real_logs_no_longer_reports_the_ecus_interventions(
    real_logs: list[Path], tmp_path: Path
):
    cfg = load_config(ME7)
    for pq in real_logs:
        s = rp.read_series(pq, cfg)
        told = rp.observe_log(cfg, s, spark_efficiency="mifa_w/mibas_w")
        m, se = told.report, told.report.spark_efficiency
        assert se is not None and m.rms_disturbance_mg is not None
        assert se.rms_disturbance_mg_without == pytest.approx(
            rp.observe_log(cfg, s).report.rms_disturbance_mg
        )
        assert se.rms_disturbance_mg_without is not None
        assert m.rms_disturbance_mg < 0.6 * se.rms_disturbance_mg_without  # 26/55, 16/57 mg
        # what the observer saw is the ECU's basic torque (independent: its own channel)
        eta = told.spark_efficiency
        assert eta is not None
        ok = np.isfinite(eta)
        np.testing.assert_allclose(
            (s.torque / eta)[ok], 6.0 * s.extra["mibas_w"][ok], rtol=1e-9
        )  # MDNORM 600 N·m / 100 %
        assert se.strokes_unknown == int(np.count_nonzero(~ok))  # fuel cut: missing torque
    out = tmp_path / "r.json"
    argv = ["replay", str(real_logs[0]), "--config", str(ME7), "--json", str(out)]
    assert hil_main([*argv, "--spark-efficiency", "mifa_w/mibas_w"]) == 0
    assert json.loads(out.read_text())["spark_efficiency"]["channel"] == "mifa_w/mibas_w"


def test_cli_figures_and_refusals(tmp_path: Path, capfd: pytest.CaptureFixture[str]):
    out = tmp_path / "sim.json"
    argv = ["simulate", "--strokes", "600", "--set", "spark.enabled=true", "--json", str(out)]
    assert hil_main([*argv, "--plot", str(tmp_path / "sim.png")]) == 0
    assert set(json.loads(out.read_text())) >= NEW_KEYS
    assert "air path only" in capfd.readouterr().out
    assert (tmp_path / "sim.png").stat().st_size > 10_000
    log = ROOT / "tests" / "data" / "mvem_throttle_step.asc"
    argv = ["replay", str(log), "--to-bus", "--spark-efficiency", "eta"]
    assert hil_main(argv) == 2
    assert "--spark-efficiency cannot apply with --to-bus" in capfd.readouterr().err


def test_a_can_log_of_the_bench_carries_the_ignition_commands(tmp_path: Path):
    log = tmp_path / "bench.asc"
    run_bench(load_config(None, SPARK), 260, log)
    codec = FrameCodec()
    got = [codec.decode(m) for m in can.LogReader(str(log))]
    ign = [d.value for d in got if d.name == IgnitionCommand.NAME]
    assert len(ign) == 260 and all(d.ok for d in got if d.name == IgnitionCommand.NAME)
    assert any(isinstance(v, IgnitionCommand) and v.efficiency < 1.0 for v in ign)
