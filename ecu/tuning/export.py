"""``ecu tune-q --toml``: the tuned Q as an ``[observer]`` section ``--config`` accepts."""

from __future__ import annotations

import tomllib

from ecu.config import Config, build_config, nominal_section
from ecu.errors import ConfigError, EcuDobError
from ecu.model import DemParameters
from ecu.tuning.report import TuneReport

__all__ = ["TuneError", "observer_toml"]


class TuneError(EcuDobError):
    """No Q could be certified, or the box cannot be built."""


def _list(xs: list[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in xs) + "]"


def observer_toml(report: TuneReport, nominal: DemParameters, transport_delay: int) -> str:
    """``[observer]`` with the tuned Q, preceded by the ``[nominal]`` it was certified for
    (so the file is a complete calibration for ``ecu run`` / ``hil bench --config``).

    Raises
    ------
    TuneError
        If the Q is not certified within the margin (nothing is written then).
    """
    if not report.certified:
        raise TuneError(
            f"no Q of order {report.order} could be certified within the margin "
            f"{report.margin:g} (best certified sup|QΔ| {report.certified_max_abs_q_delta:.3f}): "
            "no [observer] section written"
        )
    lines = [
        f"# ecu tune-q: order {report.order}, rejection bandwidth {report.bandwidth:.4f} "
        f"rad/stroke ({report.bandwidth_ratio_to_paper or 0.0:.3f}× the paper's Q), certified "
        f"sup|QΔ| ≤ {report.certified_max_abs_q_delta:.4f} (margin {report.margin:g})",
        f"# over K {report.box['K']}, F {report.box['F']}, X {report.box['X']}, "
        f"eta {report.box['eta']} ({report.box['source']})",
        *nominal_section(nominal.model_dump()),
        "[observer]",
        f"q_num = {_list(report.q_num)}",
        f"q_den = {_list(report.q_den)}",
        f"transport_delay = {transport_delay}",
        "",
    ]
    text = "\n".join(lines)
    try:
        build_config(tomllib.loads(text), Config)
    except (ConfigError, tomllib.TOMLDecodeError) as exc:
        raise TuneError(f"the tuned Q is not a valid configuration: {exc}") from None
    return text
