"""IIR filters with explicit state, stepped once per stroke or run over a batch.

The realisation is the transposed direct form II of ``scipy.signal.lfilter``, with the same
state convention (``zi``/``zf`` of length ``max(len(num), len(den)) - 1``), so a state
taken from one path continues bit-for-bit in the other. The per-stroke path works on plain
Python floats: at one sample per call numpy's per-call overhead would dominate.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from ecu.lti.tf import FloatArray, TransferFunction


class LinearFilter:
    """A causal SISO filter y = H(z) x with explicit state.

    Parameters
    ----------
    tf : TransferFunction
        The filter. Coefficients are normalised so that ``den[0] == 1``.
    zi : array_like, optional
        Initial state (``lfilter`` convention). Zero if omitted.

    Attributes
    ----------
    step : callable
        ``step(x) -> y``: advance one stroke with input ``x`` and return the output.
    peek : callable
        ``peek(x) -> y``: the output that ``step(x)`` would return, without changing the
        state.

    Notes
    -----
    ``step`` realises, for state s of length n,

        y = b0·x + s0
        s_i = b_{i+1}·x − a_{i+1}·y + s_{i+1}   (s_n ≡ 0)

    It is generated once per filter with the coefficients bound and the state in closure
    cells, the recursion unrolled in this order: the same operations in the same order as
    the loop, so the same floats (and ``lfilter``'s), at a third of the loop's cost.

    Examples
    --------
    The step response of Q = 0.3 / (1 − 0.7 z⁻¹), one stroke at a time and as a batch:

    >>> from ecu.lti import LinearFilter, TransferFunction
    >>> q = TransferFunction([0.3], [1.0, -0.7])
    >>> f = LinearFilter(q)
    >>> [round(f.step(1.0), 3) for _ in range(4)]
    [0.3, 0.51, 0.657, 0.76]
    >>> y, state = LinearFilter(q).filter([1.0, 1.0, 1.0, 1.0])
    >>> y.round(3).tolist(), bool(state[0] == f.state[0])  # the same floats, the same state
    ([0.3, 0.51, 0.657, 0.76], True)
    >>> f.reset_steady(1.0)  # steady state at a constant input
    >>> round(f.step(1.0), 9)
    1.0
    """

    __slots__ = ("_a", "_b", "_gain", "_get", "_n", "_put", "peek", "step", "tf")

    step: Callable[[float], float]
    peek: Callable[[float], float]

    def __init__(self, tf: TransferFunction, zi: ArrayLike | None = None) -> None:
        self.tf = tf.normalized()
        n = self.tf.order
        b = np.zeros(n + 1)
        a = np.zeros(n + 1)
        b[: len(self.tf.num)] = self.tf.num
        a[: len(self.tf.den)] = self.tf.den
        self._b: list[float] = b.tolist()
        self._a: list[float] = a.tolist()
        self._n = n
        self.step, self.peek, self._get, self._put = _unrolled(n)(
            *self._b, *self._a[1:], *([0.0] * n)
        )
        self._gain: list[float] | None = None  # the steady-state gain, once a reset needs it
        if zi is not None:
            self.reset(zi)

    def __copy__(self) -> LinearFilter:
        return LinearFilter(self.tf, self.state)

    def __deepcopy__(self, memo: dict[int, object]) -> LinearFilter:
        return LinearFilter(self.tf, self.state)

    # -- state -----------------------------------------------------------------------
    @property
    def state(self) -> FloatArray:
        """A copy of the current state (``zf`` after the last step)."""
        return np.asarray(self._get(), dtype=float)

    def reset(self, zi: ArrayLike | None = None) -> None:
        """Set the state (zero if ``zi`` is None)."""
        if zi is None:
            self._put([0.0] * self._n)
            return
        z = np.asarray(zi, dtype=float).ravel()
        if z.size != self._n:
            raise ValueError(f"filter state must have {self._n} elements, got {z.size}")
        self._put(z.tolist())

    def _steady_gain(self) -> list[float]:
        """g with the steady state for a constant input x equal to g·x, element by element
        (numpy's ``LinAlgError`` for a pole at z = 1: no steady state)."""
        n = self._n
        if n == 0:
            return []
        # Fixed point of the state update s = A s + B x (as scipy.signal.lfilter_zi):
        # A has −a[1:] in its first column and ones on the superdiagonal, B = b[1:] − a[1:]·b0.
        a = np.asarray(self._a[1:])
        A = np.eye(n, k=1)
        A[:, 0] = -a
        B = np.asarray(self._b[1:]) - a * self._b[0]
        gain: list[float] = np.linalg.solve(np.eye(n) - A, B).tolist()
        return gain

    def steady_state(self, x: float) -> FloatArray:
        """The state in which a constant input ``x`` gives a constant output H(1)·x."""
        return np.asarray(self._steady_list(x), dtype=float)

    def _steady_list(self, x: float) -> list[float]:
        # Solved at the first reset and kept (a filter's coefficients never change), so
        # that the next ones — the ECU's first stroke, a restart of the observer; the
        # controller resets once when it is built — are a few multiplications.
        gain = self._gain
        if gain is None:
            gain = self._gain = self._steady_gain()
        x = float(x)
        return [g * x for g in gain]  # (the float products numpy's ``g * x`` makes)

    def reset_steady(self, x: float) -> None:
        """Reset to the steady state for constant input ``x``."""
        self._put(self._steady_list(x))

    # -- batch path ------------------------------------------------------------------
    def filter(self, x: ArrayLike, *, advance: bool = True) -> tuple[FloatArray, FloatArray]:
        """Filter a whole series from the current state.

        Parameters
        ----------
        x : array_like
            Input series, one sample per stroke.
        advance : bool
            If True (default) the filter's state moves to the end of the series.

        Returns
        -------
        y, zf : ndarray
            Output series and final state.
        """
        xs = np.asarray(x, dtype=float)
        if self._n == 0:
            y = self._b[0] * xs
            return y, np.zeros(0)
        from scipy import signal  # the batch path only: importing scipy.signal costs ~1 s

        y, zf = signal.lfilter(self._b, self._a, xs, zi=np.asarray(self._get()))
        if advance:
            self._put(np.asarray(zf, dtype=float).tolist())
        return np.asarray(y, dtype=float), np.asarray(zf, dtype=float)


_Unrolled = tuple[
    Callable[[float], float],
    Callable[[float], float],
    Callable[[], list[float]],
    Callable[[Sequence[float]], None],
]


@functools.cache
def _unrolled(n: int) -> Callable[..., _Unrolled]:
    """The factory of the unrolled step of an order-``n`` filter: called with
    ``b0 … bn, a1 … an, s0 … s(n−1)``, it returns ``(step, peek, get, put)`` sharing the
    state cells (``get``/``put``: the state as a list)."""
    b = [f"b{i}" for i in range(n + 1)]
    a = [f"a{i}" for i in range(1, n + 1)]
    st = [f"s{i}" for i in range(n)]
    head = f"    def step(x):\n        nonlocal {', '.join(st)}\n" if n else "    def step(x):\n"
    lines = [f"def factory({', '.join(b + a + st)}):", head.rstrip("\n")]
    lines.append("        y = b0 * x + s0" if n else "        y = b0 * x + 0.0")
    for i in range(n - 1):
        lines.append(f"        s{i} = b{i + 1} * x - a{i + 1} * y + s{i + 1}")
    if n:
        lines.append(f"        s{n - 1} = b{n} * x - a{n} * y")
    lines.append("        return y")
    lines.append("    def peek(x):")
    lines.append("        return b0 * x + s0" if n else "        return b0 * x + 0.0")
    lines.append("    def get():")
    lines.append(f"        return [{', '.join(st)}]")
    lines.append("    def put(v):")
    if n:
        lines.append(f"        nonlocal {', '.join(st)}")
        lines.append(f"        {', '.join(st)}, = v")
    else:
        lines.append("        pass")
    lines.append("    return step, peek, get, put")
    env: dict[str, object] = {}
    exec("\n".join(lines), env)  # our own source: n is an int
    factory: Callable[..., _Unrolled] = env["factory"]  # type: ignore[assignment]
    return factory


class DelayLine:
    """z⁻ᵈ on a per-stroke stream: ``step(x)`` returns the input of ``d`` strokes ago.

    Parameters
    ----------
    d : int
        Delay in strokes (``>= 0``).
    initial : float
        The value the line is filled with (the "past" before stroke 0).
    """

    __slots__ = ("_buf", "d")

    def __init__(self, d: int, initial: float = 0.0) -> None:
        if d < 0:
            raise ValueError(f"delay must be >= 0 strokes, got {d}")
        self.d = d
        self._buf: deque[float] = deque([initial] * d, maxlen=d) if d else deque()

    def step(self, x: float) -> float:
        """Push ``x`` and return the sample of ``d`` strokes ago."""
        if self.d == 0:
            return x
        out = self._buf[0]
        self._buf.append(x)
        return out

    def peek(self) -> float:
        """The value the next ``step`` returns."""
        return self._buf[0] if self.d else float("nan")

    def reset(self, value: float = 0.0) -> None:
        """Fill the line with ``value`` (in place: :attr:`buffer` stays the same object)."""
        self._buf.clear()
        self._buf.extend([value] * self.d)

    @property
    def state(self) -> tuple[float, ...]:
        """Oldest first."""
        return tuple(self._buf)

    def load(self, values: Sequence[float]) -> None:
        """Set the contents, oldest first (length ``d``)."""
        if len(values) != self.d:
            raise ValueError(f"delay line holds {self.d} values, got {len(values)}")
        self._buf.clear()
        self._buf.extend(values)

    @property
    def buffer(self) -> deque[float]:
        """The line itself, oldest first (``d > 0``: ``buffer[0]`` is what the next
        ``step`` returns, ``buffer.append(x)`` is ``step(x)``); the same object for the
        line's life, for a hot loop to bind."""
        return self._buf
