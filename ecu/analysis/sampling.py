"""Monte-Carlo robust-design sweep: sup|QΔ| and the model-matching error at ω_b for many
random plants of the uncertainty box (``ecu analyze --samples N``).

The plants are drawn uniformly from the box of ``analysis.box`` (K, F, X, η; the other
parameters are the plant's), and for each one, on the frequency grid of the study
(``analysis.frequencies``, :func:`ecu.analysis.loop.frequency_grid`),

    Δ = G_act/G_nom − 1,   sup_ω |Q Δ|,   |G_DOB/G_nom|(ω_b) = |1 + Δ| / |1 + Q z⁻ᴸ Δ|

exactly as :class:`ecu.analysis.loop.DobLoop` computes them for one plant, but vectorised
over plants with numpy: the DEM's frequency response in closed form (eq. 4 with z⁻ⁿ),

    G̃(e^{jω}) = C'·((1−K) − (F−K) z⁻ⁿ) / ((1 − z⁻¹/(1+X))·(1 − F z⁻ⁿ)),

evaluated on blocks of plants × frequencies (:data:`BLOCK_ELEMENTS` complex values at a
time, a few ten MB). The plants come in chunks, each drawn from its own child of one
``numpy.random.SeedSequence(seed)``, so the result depends on ``seed`` and ``samples``
only — not on the chunk size's split over workers, nor on how many workers ran them.

The fraction of plants that fail the small-gain condition (sup|QΔ| ≥ 1) is reported with
its exact (Clopper–Pearson) 95 % confidence interval. This module is pure apart from
:func:`dask_map`, which runs the chunks on the project's one distributed engine
(:mod:`ecu.cluster`, which ``hil fleet`` runs on too); it imports nothing of ``hil``.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from ecu.analysis.loop import PAPER_BANDWIDTH, frequency_grid
from ecu.analysis.study import BOX_AXES, BoxPoint
from ecu.cluster import LOOPBACK, distributed_api, local_cluster, max_workers, quiet_distributed
from ecu.config import Config
from ecu.errors import ConfigError
from ecu.model import DemParameters, require_same_cylinders
from ecu.report import Report

__all__ = [  # with the cluster's names, which hil.fleet.engine imports from here
    "BLOCK_ELEMENTS",
    "LOOPBACK",
    "ChunkResult",
    "ChunkSpec",
    "SamplingProblem",
    "SamplingReport",
    "clopper_pearson",
    "dask_map",
    "distributed_api",
    "evaluate_plants",
    "local_cluster",
    "quiet_distributed",
    "sample_box",
    "sample_chunk",
    "sample_study",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

BLOCK_ELEMENTS: Final[int] = 1 << 16
"""Plants × frequencies evaluated at once (0.5 MB per temporary: the block stays in cache)."""

ChunkMapper = Callable[
    [Callable[["ChunkSpec"], "ChunkResult"], Sequence["ChunkSpec"]], Iterable["ChunkResult"]
]
"""Runs the chunk function over the chunks (the built-in ``map``, or :func:`dask_map`'s)."""


@dataclass(frozen=True)
class SamplingProblem:
    """Everything a chunk needs: the nominal model, Q, the plant's fixed parameters, the box
    and the frequency grid (plain numbers, cheap to send to a worker).

    Attributes
    ----------
    nominal : DemParameters
        The nominal model.
    base : DemParameters
        The plant; its K, F, X, η are replaced by the drawn ones.
    q_num, q_den : tuple of float
        Q(z), powers of z⁻¹.
    loop_delay : int
        L = d + transport delay, strokes.
    bandwidth : float
        ω_b, rad/stroke.
    ranges : tuple of (float, float)
        The box, per axis of :data:`ecu.analysis.study.BOX_AXES`.
    frequencies : int
        Points of the log-spaced grid in (0, π].
    """

    nominal: DemParameters
    base: DemParameters
    q_num: tuple[float, ...]
    q_den: tuple[float, ...]
    loop_delay: int
    bandwidth: float
    ranges: tuple[tuple[float, float], ...]
    frequencies: int

    @classmethod
    def from_config(cls, cfg: Config) -> SamplingProblem:
        """The problem of ``cfg`` (``nominal``, ``observer``, ``plant``, ``analysis``).

        Raises
        ------
        ConfigError
            Nominal model and plant of different cylinder counts, or a box whose bounds
            are not ordered.
        """
        nominal = cfg.nominal.dem()
        base = cfg.plant.dem()
        require_same_cylinders(nominal, base)
        nominal.require_minimum_phase()
        ranges = tuple(
            (float(lo), float(hi)) for lo, hi in (getattr(cfg.analysis.box, a) for a in BOX_AXES)
        )
        for axis, (lo, hi) in zip(BOX_AXES, ranges, strict=True):
            if not lo <= hi:
                raise ConfigError(f"analysis.box.{axis} = [{lo:g}, {hi:g}] is not a range")
        return cls(
            nominal=nominal,
            base=base,
            q_num=tuple(cfg.observer.q_num),
            q_den=tuple(cfg.observer.q_den),
            loop_delay=cfg.nominal.d + cfg.observer.transport_delay,
            bandwidth=float(cfg.analysis.bandwidth),
            ranges=ranges,
            frequencies=int(cfg.analysis.frequencies),
        )


def _dem_response(
    K: FloatArray, F: FloatArray, X: FloatArray, eta: FloatArray, base: DemParameters, w: FloatArray
) -> ComplexArray:
    """G̃(e^{jω}) of the plants (rows) at ``w`` (columns), without the delay."""
    n = base.cylinders
    z1 = np.exp(-1j * w)[None, :]
    zn = np.exp(-1j * n * w)[None, :]
    gain = (base.Hu * eta / (4.0 * math.pi / n) / base.afr * X / (1.0 + X))[:, None]
    num = (1.0 - K)[:, None] - (F - K)[:, None] * zn
    den = (1.0 - z1 / (1.0 + X)[:, None]) * (1.0 - F[:, None] * zn)
    return np.asarray(gain * num / den, dtype=np.complex128)


def _polyval_z(c: Sequence[float], w: FloatArray) -> ComplexArray:
    zinv = np.exp(-1j * w)
    return np.asarray(np.polyval(np.asarray(c, dtype=float)[::-1], zinv), dtype=np.complex128)


def evaluate_plants(
    problem: SamplingProblem,
    K: FloatArray,
    F: FloatArray,
    X: FloatArray,
    eta: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """sup|QΔ| over the grid, where it lies, and the model-matching error at ω_b.

    Parameters
    ----------
    problem : SamplingProblem
        Nominal model, Q, plant, grid.
    K, F, X, eta : ndarray
        The plants' fuel adhesion, film retention, manifold ratio, efficiency (one each).

    Returns
    -------
    sup_abs_q_delta : ndarray
        sup_ω |Q Δ|, –.
    omega_sup : ndarray
        The grid frequency of the sup, rad/stroke.
    model_matching_error_db : ndarray
        20·log10 |G_DOB/G_nom| at ω_b, dB.
    """
    K, F, X, eta = (np.asarray(a, dtype=np.float64).ravel() for a in (K, F, X, eta))
    w = frequency_grid(problem.frequencies)
    nom = problem.nominal
    base = problem.base
    lag = base.d - nom.d  # G_act/G_nom keeps the delays' difference
    q_w = _polyval_z(problem.q_num, w) / _polyval_z(problem.q_den, w)
    g_nom = nom.undelayed_tf().freqresp(w)
    ratio_w = np.exp(-1j * lag * w) / g_nom  # G_act/G_nom = G̃_act · this
    # |QΔ|² = |a·G̃_act − b|² with a = Q·ratio, b = Q, written over the common
    # denominator (1 − p z⁻¹)(1 − F z⁻ⁿ), p = 1/(1+X): the numerator is a real combination
    # of six complex functions of ω and the denominator's magnitude a product of two real
    # ones, so a block of plants × frequencies is four small matrix products.
    ncyl = base.cylinders
    z1 = np.exp(-1j * w)
    zn = np.exp(-1j * ncyl * w)
    a_w = q_w * ratio_w
    basis = np.stack([a_w, a_w * zn, q_w, q_w * z1, q_w * zn, q_w * z1 * zn])
    basis_re = np.ascontiguousarray(basis.real)
    basis_im = np.ascontiguousarray(basis.imag)
    cos1 = np.stack([np.ones_like(w), -2.0 * np.cos(w), np.ones_like(w)])
    cosn = np.stack([np.ones_like(w), -2.0 * np.cos(ncyl * w), np.ones_like(w)])
    gain = base.Hu * eta / (4.0 * math.pi / ncyl) / base.afr * X / (1.0 + X)
    pole = 1.0 / (1.0 + X)
    coef = np.stack(
        [gain * (1.0 - K), -gain * (F - K), -np.ones_like(K), pole, F, -pole * F], axis=1
    )
    d1 = np.stack([np.ones_like(K), pole, pole * pole], axis=1)
    d2 = np.stack([np.ones_like(K), F, F * F], axis=1)
    n = K.size
    sup = np.empty(n)
    at = np.empty(n)
    step = max(1, BLOCK_ELEMENTS // max(w.size, 1))
    # three work buffers for every block: no allocation in the loop (a worker of Dask sets
    # MALLOC_TRIM_THRESHOLD_, which makes every large temporary a fresh mmap)
    num2 = np.empty((min(step, n), w.size))
    im = np.empty_like(num2)
    den = np.empty_like(num2)
    for lo in range(0, n, step):
        m = min(n, lo + step) - lo
        s = slice(lo, lo + m)
        a, b, c = num2[:m], im[:m], den[:m]
        np.matmul(coef[s], basis_re, out=a)
        np.matmul(coef[s], basis_im, out=b)
        np.multiply(a, a, out=a)
        np.multiply(b, b, out=b)
        a += b
        np.matmul(d1[s], cos1, out=b)
        np.matmul(d2[s], cosn, out=c)
        b *= c
        a /= b
        i = np.argmax(a, axis=1)
        sup[s] = np.sqrt(a[np.arange(m), i])
        at[s] = w[i]
    wb = np.array([problem.bandwidth])
    g_b = _dem_response(K, F, X, eta, base, wb)[:, 0]
    ratio = g_b * (np.exp(-1j * lag * wb) / nom.undelayed_tf().freqresp(wb))[0]
    q_b = (_polyval_z(problem.q_num, wb) / _polyval_z(problem.q_den, wb))[0]
    delta_b = ratio - 1.0
    mm = ratio / (1.0 + q_b * np.exp(-1j * wb[0] * problem.loop_delay) * delta_b)
    mm_db = 20.0 * np.log10(np.maximum(np.abs(mm), 1e-12))
    return sup, at, np.asarray(mm_db, dtype=np.float64)


def sample_box(
    problem: SamplingProblem, n: int, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``n`` plants drawn uniformly from the box: K, F, X, η."""
    cols = [rng.uniform(lo, hi, n) if hi > lo else np.full(n, lo) for lo, hi in problem.ranges]
    return cols[0], cols[1], cols[2], cols[3]


@dataclass(frozen=True)
class ChunkSpec:
    """One chunk of the sweep: its plants are drawn from child ``index`` of the seed."""

    problem: SamplingProblem
    seed: int
    index: int
    size: int


@dataclass(frozen=True)
class ChunkResult:
    """The figures of one chunk's plants (in the order drawn)."""

    index: int
    sup_abs_q_delta: FloatArray
    omega_sup: FloatArray
    model_matching_error_db: FloatArray
    K: FloatArray
    F: FloatArray
    X: FloatArray
    eta: FloatArray


def sample_chunk(spec: ChunkSpec) -> ChunkResult:
    """Draw and evaluate the plants of one chunk (the task a worker runs)."""
    child = np.random.SeedSequence(spec.seed).spawn(spec.index + 1)[spec.index]
    rng = np.random.default_rng(child)
    K, F, X, eta = sample_box(spec.problem, spec.size, rng)
    sup, at, mm = evaluate_plants(spec.problem, K, F, X, eta)
    return ChunkResult(spec.index, sup, at, mm, K, F, X, eta)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided confidence interval of a binomial proportion k/n."""
    from scipy.special import betaincinv

    if n <= 0:
        return (0.0, 1.0)
    alpha = 1.0 - level
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha / 2.0))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1.0 - alpha / 2.0))
    return lo, hi


@dataclass
class SamplingReport(Report):
    """``ecu analyze --samples N``: the Monte-Carlo sweep of the uncertainty box.

    Attributes
    ----------
    samples : int
        Plants drawn.
    seed : int
        Seed of the draw.
    bandwidth : float
        ω_b, rad/stroke.
    frequencies : int
        Grid points.
    small_gain_failures : int
        Plants with sup|QΔ| ≥ 1.
    failure_fraction : float
        Their fraction, –.
    failure_fraction_ci95 : list of float
        Clopper–Pearson 95 % interval of the fraction, ``[low, high]``.
    max_abs_q_delta : dict of str to float
        sup|QΔ| over the plants: ``min``, ``p50``, ``p95``, ``p99``, ``max``.
    model_matching_error_db : dict of str to float
        |G_DOB/G_nom| at ω_b over the plants, dB: ``min``, ``p50``, ``p95``, ``max`` and
        ``max_abs``.
    worst : dict
        The plant with the largest sup|QΔ|: ``at`` (K, F, X, eta), ``max_abs_q_delta``,
        ``omega``.
    chunks : int
        Chunks evaluated.
    """

    samples: int
    seed: int
    bandwidth: float
    frequencies: int
    small_gain_failures: int
    failure_fraction: float
    failure_fraction_ci95: list[float]
    max_abs_q_delta: dict[str, float]
    model_matching_error_db: dict[str, float]
    worst: dict[str, Any]
    chunks: int


def _chunks(problem: SamplingProblem, samples: int, seed: int, chunk_size: int) -> list[ChunkSpec]:
    size = max(1, int(chunk_size))
    return [
        ChunkSpec(problem, seed, i, min(size, samples - a))
        for i, a in enumerate(range(0, samples, size))
    ]


def sample_study(
    cfg: Config,
    samples: int,
    *,
    seed: int = 0,
    chunk_size: int = 50_000,
    scheduler: str | None = None,
    workers: int | None = None,
    mapper: ChunkMapper | None = None,
    on_plant: Callable[[int], object] | None = None,
) -> SamplingReport:
    """Draw ``samples`` plants from the box of ``cfg`` and evaluate them, chunk by chunk.

    Parameters
    ----------
    cfg : Config
        ``nominal``, ``observer``, ``plant``, ``analysis`` (``box``, ``bandwidth``,
        ``frequencies``).
    samples : int
        Plants to draw (> 0).
    seed : int
        Seed; the result depends on it and on ``samples`` and ``chunk_size`` only.
    chunk_size : int
        Plants per chunk (per task on a cluster).
    scheduler : str, optional
        A running Dask scheduler (``tcp://host:8786``) to run the chunks on.
    workers : int, optional
        Without ``scheduler``: run on a LocalCluster of this many processes on
        127.0.0.1 (None or 0: in this process).
    mapper : callable, optional
        Runs the chunk function over the chunks instead (``map``-like).
    on_plant : callable, optional
        Called with the plants evaluated so far, as each chunk's result comes in (a
        progress bar).

    Raises
    ------
    ConfigError
        ``samples`` not positive, or an inconsistent configuration.
    """
    if samples <= 0:
        raise ConfigError(f"--samples must be a positive number of plants, got {samples}")
    problem = SamplingProblem.from_config(cfg)
    specs = _chunks(problem, samples, seed, chunk_size)
    results: list[ChunkResult] = []

    def gather(done: Iterable[ChunkResult]) -> None:
        n = 0
        for r in done:
            results.append(r)
            n += r.sup_abs_q_delta.size
            if on_plant is not None:
                on_plant(n)

    if mapper is not None:
        gather(mapper(sample_chunk, specs))
    elif scheduler is None and not workers:
        gather(sample_chunk(s) for s in specs)
    else:
        with dask_map(scheduler, workers) as run:
            gather(run(sample_chunk, specs))
    results.sort(key=lambda r: r.index)
    sup = np.concatenate([r.sup_abs_q_delta for r in results])
    mm = np.concatenate([r.model_matching_error_db for r in results])
    fails = int(np.count_nonzero(~(sup < 1.0)))
    lo, hi = clopper_pearson(fails, sup.size)
    j = int(np.argmax(sup))
    offsets = np.cumsum([0] + [r.sup_abs_q_delta.size for r in results])
    c = int(np.searchsorted(offsets, j, side="right") - 1)
    r = results[c]
    i = j - int(offsets[c])
    at = BoxPoint(K=float(r.K[i]), F=float(r.F[i]), X=float(r.X[i]), eta=float(r.eta[i]))
    p = np.percentile
    return SamplingReport(
        samples=int(sup.size),
        seed=seed,
        bandwidth=problem.bandwidth,
        frequencies=problem.frequencies,
        small_gain_failures=fails,
        failure_fraction=fails / sup.size,
        failure_fraction_ci95=[lo, hi],
        max_abs_q_delta={
            "min": float(sup.min()),
            "p50": float(p(sup, 50)),
            "p95": float(p(sup, 95)),
            "p99": float(p(sup, 99)),
            "max": float(sup.max()),
        },
        model_matching_error_db={
            "min": float(mm.min()),
            "p50": float(p(mm, 50)),
            "p95": float(p(mm, 95)),
            "max": float(mm.max()),
            "max_abs": float(np.max(np.abs(mm))),
        },
        worst={
            "at": at.to_json(),
            "max_abs_q_delta": float(sup[j]),
            "omega": float(r.omega_sup[i]),
        },
        chunks=len(results),
    )


@contextlib.contextmanager
def dask_map(scheduler: str | None, workers: int | None) -> Iterator[ChunkMapper]:
    """A ``map`` that runs the chunks on Dask: a running scheduler, or a
    :func:`local_cluster` of ``workers`` processes (default the CPU count).

    Raises
    ------
    ConfigError
        No scheduler answers, or ``workers`` is beyond the limit (one line).
    """
    dist = distributed_api()

    def run(
        fn: Callable[[ChunkSpec], ChunkResult], specs: Sequence[ChunkSpec]
    ) -> list[ChunkResult]:
        futures = [client.submit(fn, s, pure=False) for s in specs]
        out = []
        for fut in dist.as_completed(futures):
            out.append(fut.result())
            fut.release()
        return out

    if scheduler is None:
        with local_cluster(workers or min(os.cpu_count() or 1, max_workers())) as client:
            yield run
        return
    with quiet_distributed():  # its per-worker lines stay off stderr
        try:
            client = dist.Client(scheduler, timeout="20s")
        except Exception as exc:
            msg = " ".join(str(exc).split())[:200]
            raise ConfigError(f"--scheduler {scheduler!r}: no scheduler answers ({msg})") from None
        with client:
            yield run


PAPER_BANDWIDTH_RAD = PAPER_BANDWIDTH
"""ω_b of the paper, rad/stroke (re-exported for the sweep's callers)."""
