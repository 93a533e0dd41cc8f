"""TorqueController: exact tracking on the nominal plant, robustness, limits, modes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.control import ActuatorLimits, Mode, TorqueController
from ecu.lti import TransferFunction
from hil.plants import DemPlant
from hil.scenarios import reference_profile
from hil.simulation import run_loop, simulate
from tests.conftest import linear_config

Q = TransferFunction([0.3], [1.0, -0.7])


@pytest.mark.parametrize("lam", [0, 1])
def test_nominal_plant_tracks_exactly_after_d_strokes_with_preview(lam):
    cfg = linear_config(
        "plant.K=0.5", "plant.eta=0.4", f"observer.transport_delay={lam}", "scenario.kind=sine"
    )
    r = reference_profile(cfg.scenario, 300)
    trace = run_loop(cfg, r)
    lag = cfg.nominal.d + lam  # strokes before the first command can act
    np.testing.assert_allclose(trace.torque[lag:], r[lag:], atol=1e-9)
    assert abs(trace.torque[lag - 1] - r[lag - 1]) > 1.0  # the sine has moved by then
    assert np.max(np.abs(trace.disturbance)) < 1e-9


@pytest.mark.parametrize("lam", [0, 1])
def test_without_preview_the_nominal_loop_lags_by_d_plus_lambda(lam):
    cfg = linear_config(
        "plant.K=0.5",
        "plant.eta=0.4",
        f"observer.transport_delay={lam}",
        "scenario.kind=sine",
        "feedforward.preview=false",
    )
    r = reference_profile(cfg.scenario, 300)
    trace = run_loop(cfg, r)
    lag = cfg.nominal.d + lam
    np.testing.assert_allclose(trace.torque[lag:], r[:-lag], atol=1e-9)


@pytest.mark.parametrize("kind", ["sine", "gearshift", "step"])
@pytest.mark.parametrize(
    "plant",
    [
        ["plant.eta=0.3"],
        ["plant.K=0.2", "plant.eta=0.5"],
        ["plant.K=0.65", "plant.eta=0.35", "plant.X=0.06"],
    ],
)
def test_observer_cuts_the_error_of_a_perturbed_plant(kind, plant):
    cfg = linear_config(f"scenario.kind={kind}", *plant)
    m = simulate(cfg, 1000).metrics
    assert m["rms_error"] < 0.5 * m["rms_error_feedforward_only"]


def test_k_only_mismatch_at_the_bandwidth_is_not_improved_as_the_analysis_predicts():
    # |G_DOB/G_nom − 1| at ω_b exceeds |Δ| for K_act = 0.8 (see ecu analyze): the observer
    # cannot help there, and the simulation must show the same.
    cfg = linear_config(
        "scenario.kind=sine", "scenario.amplitude=10", "plant.eta=0.4", "observer.transport_delay=0"
    )
    m = simulate(cfg, 1200).metrics
    assert m["rms_error"] > m["rms_error_feedforward_only"]
    assert m["rms_error"] / m["rms_error_feedforward_only"] == pytest.approx(
        0.578 / 0.518, rel=0.05
    )


def _controller(**kw):
    from ecu.model import DemParameters

    return TorqueController(
        DemParameters(K=0.5), Q, ActuatorLimits(20.0, 900.0, 50.0), limp_air=120.0, **kw
    )


@settings(max_examples=40, deadline=None)
@given(
    seq=st.lists(
        st.tuples(
            st.one_of(st.floats(-1e6, 1e6), st.just(math.nan), st.just(math.inf), st.none()),
            st.one_of(st.floats(-1e6, 1e6), st.just(math.nan)),
            st.one_of(st.floats(-1e4, 1e4), st.none(), st.just(math.nan)),
            st.sampled_from(list(Mode)),
        ),
        min_size=1,
        max_size=60,
    )
)
def test_command_always_inside_limits_and_nothing_raises(seq):
    ctrl = _controller()
    ctrl.reset(100.0)
    prev = ctrl.last_command
    for k, (torque, ref, air, mode) in enumerate(seq):
        out = ctrl.step(k, torque, ref, air=air, mode=mode)
        assert 20.0 <= out.air_command <= 900.0
        assert abs(out.air_command - prev) <= 50.0 + 1e-9
        assert math.isfinite(out.air_command)
        prev = out.air_command


def _steady_run(ctrl, plant, modes, r=100.0):
    cmd = ctrl.last_command
    outs = []
    for k, mode in enumerate(modes):
        s = plant.step(cmd)
        out = ctrl.step(k, s.torque, r, air=s.air, mode=mode)
        cmd = out.air_command
        outs.append(out)
    return outs


def _switching_run(to, reengage):
    from ecu.model import DemParameters

    ctrl = TorqueController(
        DemParameters(K=0.5),
        Q,
        ActuatorLimits(0.0, 1300.0, 1e5),
        reengage_strokes=reengage,
        limp_air=150.0,
    )
    plant_p = DemParameters(K=0.8, eta=0.3)
    plant = DemPlant(plant_p)
    u0 = plant_p.steady_state_air(100.0)
    plant.reset_steady(u0)
    ctrl.reset(100.0, u0)
    modes = [Mode.OBSERVER_ACTIVE] * 50 + [to] * 60 + [Mode.OBSERVER_ACTIVE] * 250
    outs = _steady_run(ctrl, plant, modes)
    return outs, np.array([o.air_command for o in outs]), plant


@pytest.mark.parametrize("to", [Mode.FEEDFORWARD_ONLY, Mode.LIMP])
def test_mode_changes_are_bumpless_both_ways(to):
    outs, cmd, plant = _switching_run(to, reengage=10)
    # In steady state the estimate is ~ −25 % of the air: an unramped switch jumps by it.
    jump = abs(outs[49].disturbance) if to is Mode.FEEDFORWARD_ONLY else abs(cmd[49] - 150.0)
    assert jump > 50.0
    for s in (50, 110):  # the strokes at which the mode changes
        assert abs(cmd[s] - cmd[s - 1]) < jump / 5
    assert np.max(np.abs(np.diff(cmd))) < jump / 2
    assert outs[55].mode is to and outs[-1].mode is Mode.OBSERVER_ACTIVE
    if to is Mode.LIMP:
        assert cmd[105] == pytest.approx(150.0)
    assert plant.peek_torque() == pytest.approx(100.0, abs=0.05)  # back on the reference
    # Without the ramp the same switch does jump: the check above can fail.
    _, raw, _ = _switching_run(to, reengage=0)
    assert max(abs(raw[50] - raw[49]), abs(raw[110] - raw[109])) > 0.8 * jump


def test_held_mode_freezes_the_estimate():
    from ecu.model import DemParameters

    ctrl = _controller()
    plant = DemPlant(DemParameters(K=0.8, eta=0.3))
    plant.reset_steady(300.0)
    ctrl.reset(100.0, 300.0)
    outs = _steady_run(ctrl, plant, [Mode.OBSERVER_ACTIVE] * 5 + [Mode.OBSERVER_HELD] * 10)
    held = {o.disturbance for o in outs[5:]}
    assert len(held) == 1


def test_disabled_observer_means_feedforward_only():
    ctrl = _controller(observer_enabled=False)
    ctrl.reset(100.0)
    out = ctrl.step(0, 90.0, 100.0, mode=Mode.OBSERVER_ACTIVE)
    assert out.mode is Mode.FEEDFORWARD_ONLY
    assert out.applied_disturbance == 0.0


def test_target_stroke_is_k_plus_transport_delay():
    assert _controller(transport_delay=1).step(41, 100.0, 100.0).target_stroke == 42
    assert _controller(transport_delay=0).step(41, 100.0, 100.0).target_stroke == 41
