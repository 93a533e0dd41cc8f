# cython: language_level=3, boundscheck=False, wraparound=False, cdivision=True
"""The air path's stroke in C: :meth:`TorqueController.step` on C doubles.

:class:`NativeController` is built from a :class:`~ecu.control.TorqueController` and
steps as it does, float for float: the same operations in the same order on IEEE doubles
(Python's ``float`` is one), so the same commands, estimates and states to the last bit
(``tests/test_native.py`` steps both side by side through every mode, restart and invalid
input). What changes is where the numbers live: the four filters (G̃_nom⁻¹ of the
feed-forward, G̃_nom⁻¹, Q and G̃_nom of the observer), the delay line z⁻ᵈ and the
controller's own state are C structs, the step a C function — no Python float, closure or
attribute between the torque in and the command out. Only the :class:`ControllerOutput`
is a Python object.

The Python controller stays the reference and does what is rare: every reset (the steady
states of the filters, from the gains each solves once) and the observer's restart after a
long gap are computed by it and the state copied in. It is also the fallback: ``ecu.control.stroke_controller`` returns it
where this module is not built (no Cython or C compiler, ``ECU_DOB_PURE=1``) and with the
ignition path of the torque split, which runs as Python.

Compiled with ``-ffp-contract=off`` (``scripts/build_accel.py``): a compiler that fused
``b·x − a·y`` into one multiply-add (the default of GCC where the CPU has one, e.g. ARM64)
would round once where Python rounds twice.
"""

import math

from libc.math cimport NAN, isfinite

from ecu.control.controller import Mode, TorqueController, _output

cdef enum:
    MAX_ORDER = 16  # the configuration allows Q up to 15, the model 13 (12 cylinders)
    MAX_DELAY = 64  # and d up to 16 strokes

cdef object _MODES = tuple(Mode)  # Mode by value: the output carries the member
cdef object _nan = math.nan  # the object itself: outputs compare equal field by field

# Mode values (the DBC's Mode signal)
cdef enum:
    ACTIVE = 0
    HELD = 1
    FEEDFORWARD_ONLY = 2
    LIMP = 3


cdef struct Filter:
    # Transposed direct form II, scipy.signal.lfilter's state convention (ecu.lti.filter).
    int n
    double b[MAX_ORDER + 1]
    double a[MAX_ORDER + 1]
    double s[MAX_ORDER]


cdef inline double _step(Filter* f, double x) noexcept nogil:
    """y = b0·x + s0; s_i = b_{i+1}·x − a_{i+1}·y + s_{i+1}; s_{n−1} = b_n·x − a_n·y
    (LinearFilter.step, the same operations in the same order)."""
    cdef int i
    cdef int n = f.n
    cdef double y
    if n == 0:
        return f.b[0] * x + 0.0
    y = f.b[0] * x + f.s[0]
    for i in range(n - 1):
        f.s[i] = f.b[i + 1] * x - f.a[i + 1] * y + f.s[i + 1]
    f.s[n - 1] = f.b[n] * x - f.a[n] * y
    return y


cdef int _load_filter(Filter* f, object lf) except -1:
    """The coefficients of an ``ecu.lti.LinearFilter`` (its state: :func:`_load_state`)."""
    cdef int i
    cdef int n = lf._n
    if n > MAX_ORDER:
        raise ValueError(f"filter order {n} > {MAX_ORDER}: the native core cannot run it")
    f.n = n
    for i in range(n + 1):
        f.b[i] = lf._b[i]
        f.a[i] = lf._a[i]
    return 0


cdef int _load_state(Filter* f, object lf) except -1:
    cdef int i
    state = lf._get()
    for i in range(f.n):
        f.s[i] = state[i]
    return 0


cdef list _state_list(Filter* f):
    return [f.s[i] for i in range(f.n)]


cdef class NativeController:
    """:class:`~ecu.control.TorqueController` with the stroke in C (the air path only).

    Parameters
    ----------
    reference : TorqueController
        The controller to step as: its configuration, and its state now. It is kept, to
        compute the resets, and is not stepped; it must not have the ignition path.

    Raises
    ------
    ValueError
        With the ignition path, a filter of order above 16 or a delay above 64 strokes.
    """

    cdef readonly object reference
    cdef readonly object nominal
    cdef readonly object limits
    cdef readonly object spark
    cdef readonly int transport_delay
    cdef readonly int reengage_strokes
    cdef readonly double limp_air
    cdef readonly bint observer_enabled
    cdef readonly int restart_after
    cdef readonly long long restarts
    cdef double air_min, air_max, rate_max
    cdef Filter ff, inv, q, model
    cdef int d
    cdef int head  # applied[head] is the oldest of the d values (the next u[k−d])
    cdef double applied[MAX_DELAY]
    cdef double estimate, equivalent_input, predicted_torque
    cdef double last_command_, last_reference, applied_estimate, offset, ramp_total
    cdef object last_reference_obj  # the reference as given (an int stays an int)
    cdef long long missing
    cdef int ramp_left, mode_
    cdef bint started

    def __init__(self, reference):
        if not isinstance(reference, TorqueController):
            raise TypeError("NativeController steps as a TorqueController: give it one")
        if reference.spark is not None:
            raise ValueError("the ignition path of the torque split runs as Python")
        d = reference.nominal.d
        if not 0 <= d <= MAX_DELAY:
            raise ValueError(f"delay d = {d} strokes > {MAX_DELAY}: the native core cannot run it")
        self.reference = reference
        self.nominal = reference.nominal
        self.limits = reference.limits
        self.spark = None
        self.transport_delay = reference.transport_delay
        self.reengage_strokes = reference.reengage_strokes
        self.limp_air = reference.limp_air
        self.observer_enabled = reference.observer_enabled
        self.restart_after = reference.restart_after
        self.restarts = reference.restarts
        self.missing = reference._missing
        self.air_min = reference.limits.air_min
        self.air_max = reference.limits.air_max
        self.rate_max = reference.limits.rate_max
        self.d = d
        obs = reference.observer
        _load_filter(&self.ff, reference.feedforward.inverse)
        _load_filter(&self.inv, obs.inverse)
        _load_filter(&self.q, obs.q)
        _load_filter(&self.model, obs.model)
        self._pull()  # the state

    # -- the state, from the reference controller --------------------------------------
    cdef void _pull_observer(self) except *:
        obs = self.reference.observer
        _load_state(&self.inv, obs.inverse)
        _load_state(&self.q, obs.q)
        _load_state(&self.model, obs.model)
        cdef int i
        past = obs.applied.state
        for i in range(self.d):
            self.applied[i] = past[i]
        self.head = 0
        self.estimate = obs.estimate
        self.equivalent_input = obs.equivalent_input
        self.predicted_torque = obs.predicted_torque

    cdef void _pull(self) except *:
        r = self.reference
        _load_state(&self.ff, r.feedforward.inverse)
        self._pull_observer()
        self.last_command_ = r._last_command
        self.last_reference = r._last_reference
        self.last_reference_obj = r._last_reference
        self.mode_ = int(r._mode)
        self.applied_estimate = r._applied_estimate
        self.offset = r._offset
        self.ramp_total = r._ramp_total
        self.ramp_left = r._ramp_left
        self.started = r._started

    def reset(self, torque, air=None, mode=Mode.OBSERVER_ACTIVE):
        """Steady state: constant torque ``torque`` produced by constant ``air``
        (:meth:`TorqueController.reset`, computed by the reference controller)."""
        self.reference.reset(torque, air, mode)
        self._pull()

    @property
    def mode(self):
        """The mode of the last step."""
        return _MODES[self.mode_]

    @property
    def last_command(self):
        """The last air command issued, mg."""
        return self.last_command_

    def state(self):
        """Everything the step remembers, as plain numbers (the tests compare it with the
        reference controller's after every stroke)."""
        return {
            "feedforward": _state_list(&self.ff),
            "inverse": _state_list(&self.inv),
            "q": _state_list(&self.q),
            "model": _state_list(&self.model),
            "applied": [self.applied[(self.head + i) % self.d] for i in range(self.d)],
            "estimate": self.estimate,
            "equivalent_input": self.equivalent_input,
            "predicted_torque": self.predicted_torque,
            "last_command": self.last_command_,
            "last_reference": self.last_reference_obj,
            "mode": self.mode_,
            "applied_estimate": self.applied_estimate,
            "offset": self.offset,
            "ramp_total": self.ramp_total,
            "ramp_left": self.ramp_left,
            "missing": self.missing,
            "restarts": self.restarts,
            "started": bool(self.started),
        }

    # -- the step ---------------------------------------------------------------------
    def step(self, long long k, torque, reference, *, air=None, mode=Mode.OBSERVER_ACTIVE):
        """One crank event: :meth:`TorqueController.step` (``torque``/``air`` None or not
        finite: missing; ``mode`` a :class:`Mode`). Never raises."""
        cdef double y = NAN if torque is None else <double>torque
        cdef double u_air = NAN if air is None else <double>air
        cdef double r = reference
        cdef int m = mode
        cdef bint torque_ok
        cdef double now_air, u_d, p, v, estimate, subtracted, c, raw, old_raw
        cdef double offset, desired, command, lo, hi, last_command
        cdef int previous, left
        cdef bint limited
        if m < 0 or m > LIMP:
            m = LIMP  # not a mode: the safest one (the ladder gives only Modes)
        torque_ok = isfinite(y)
        if not self.started:
            # (the values as given: the reference controller's reset keeps an int an int)
            start = torque if torque_ok else reference
            if isfinite(y if torque_ok else r):
                self.reset(start, air if isfinite(u_air) else None, _MODES[m])
        if not self.observer_enabled and m <= HELD:
            m = FEEDFORWARD_ONLY
        if not isfinite(r):
            r = self.last_reference
            reference = self.last_reference_obj
        self.last_reference = r
        self.last_reference_obj = reference

        last_command = self.last_command_
        if torque_ok and self.missing >= self.restart_after:
            self.reference.observer.reset(air if isfinite(u_air) else last_command, torque)
            self._pull_observer()
            self.restarts += 1
        self.missing = 0 if torque_ok else self.missing + 1

        # DisturbanceObserver.observe
        u_d = self.applied[self.head] if self.d else NAN
        p = _step(&self.model, u_d + self.estimate)
        self.predicted_torque = p
        v = _step(&self.inv, y if torque_ok else p)
        self.equivalent_input = v
        if not (m == HELD or not torque_ok):
            self.estimate = _step(&self.q, v - u_d)
        estimate = self.estimate
        if self.transport_delay == 1:
            self._record(u_air if isfinite(u_air) else last_command)

        subtracted = estimate if m <= HELD else 0.0
        c = _step(&self.ff, r)
        raw = self.limp_air if m == LIMP else c - subtracted

        previous = self.mode_
        if m != previous:
            # What the old mode would command now, including any ramp still running.
            old_raw = self.limp_air if previous == LIMP else c - self.applied_estimate
            self.ramp_total = old_raw + self.offset - raw
            self.ramp_left = self.reengage_strokes
        left = self.ramp_left
        if left > 0:
            offset = self.ramp_total * left / self.reengage_strokes
            self.ramp_left = left - 1
        else:
            offset = 0.0
        self.offset = offset

        # ActuatorLimits.apply
        desired = raw + offset
        if not isfinite(desired):
            desired = last_command
        lo = last_command - self.rate_max
        if not lo > self.air_min:
            lo = self.air_min
        hi = last_command + self.rate_max
        if not hi < self.air_max:
            hi = self.air_max
        if lo > hi:
            lo = self.air_min
            hi = self.air_max
        command = lo if lo > desired else desired
        if hi < command:
            command = hi
        limited = command != desired

        if self.transport_delay == 0:
            self._record(command)
        self.last_command_ = command
        self.mode_ = m
        self.applied_estimate = subtracted
        return _output(
            k, k + self.transport_delay, command, c, estimate, subtracted, v, offset,
            _MODES[m], limited, reference, -1, 1.0, False, _nan, 1.0,
        )

    cdef inline void _record(self, double air) noexcept:
        """DelayLine.step: the air applied in this segment; the oldest value leaves."""
        if self.d:
            self.applied[self.head] = air
            self.head = (self.head + 1) % self.d
