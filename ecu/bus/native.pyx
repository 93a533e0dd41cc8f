# cython: language_level=3, boundscheck=False, wraparound=False
"""The codec's generated packers and decoders in C.

:class:`NativePacker` packs as the packer :func:`ecu.bus.codec._make_packer` generates for
the same message — the same plan (each payload signal's shift, mask, scale, offset, physical
and raw range, in DBC order), the same rolling counter, the same bytes and frame
(``tests/test_native.py`` packs random frames both ways, over counter wraps) — with the
arithmetic on C doubles and a 64-bit word instead of Python floats and integers. It takes
the usual case only: every value a ``float`` or an ``int`` inside its signal's range. A
value to clamp (or refuse: NaN, strict), of another type, or a stroke index that is not an
``int`` goes to the generated packer, which it holds: its clamping and its errors are the
ones raised. :class:`NativeDecoder` decodes as :func:`ecu.bus.codec._make_decoder`'s
decoder. Where this module is not built, the generated Python is used directly.

``round`` is Python's: half to even, which is C's ``rint`` in the default rounding mode.
Integers convert to doubles exactly below 2⁵³, and every raw value of a signal of at most
52 bits is a double exactly: a plan with a wider signal is refused (``ValueError``), and
the codec does not offer a frame longer than 8 bytes, a SecOC-secured message or an E2E
header not at byte 0: those stay generated Python.

The objects are built as the generated code builds them — a new instance, its slots stored
(``_slot``, ``_put``: what ``STORE_ATTR_SLOT`` does), no ``__init__`` — and a class with a
slot they would not write is refused (``_covers``).
"""

from libc.math cimport rint
from libc.stdint cimport int64_t, uint64_t
from cpython.bytearray cimport PyByteArray_AS_STRING, PyByteArray_FromStringAndSize
from cpython.object cimport PyObject
from cpython.ref cimport Py_INCREF, Py_XDECREF


cdef extern from "Python.h":
    long long PyLong_AsLongLongAndOverflow(object, int*) except? -1

cdef extern from "structmember.h":
    ctypedef struct PyMemberDef:
        const char* name
        int type
        Py_ssize_t offset
        int flags
    enum:
        T_OBJECT_EX
        READONLY

cdef extern from "Python.h":
    ctypedef struct PyMemberDescrObject:
        PyMemberDef* d_member

cdef enum:
    MAX_FIELDS = 32
    MAX_EXACT_BITS = 52
    _N_MESSAGE_SLOTS = 11  # can.Message's slots but __weakref__ and data

cdef long long _EXACT = 1LL << 53  # ints below convert to doubles exactly
cdef object _new = object.__new__
cdef type _MemberDescriptor = type(type("_Probe", (), {"__slots__": ("x",)}).x)


cdef Py_ssize_t _slot(type cls, str name) except -1:
    """Where the slot ``name`` of ``cls`` (its own or a base's) lies in an instance: what
    ``STORE_ATTR_SLOT`` writes, and the slot descriptor's ``__set__`` — which the frozen
    dataclass' ``__setattr__`` bypasses too (``object.__setattr__``)."""
    descr = getattr(cls, name, None)
    if type(descr) is not _MemberDescriptor:
        raise ValueError(f"{cls.__name__}.{name} is not a slot")
    cdef PyMemberDef* m = (<PyMemberDescrObject*>descr).d_member
    if m.type != T_OBJECT_EX or m.flags & READONLY:
        raise ValueError(f"{cls.__name__}.{name} is not a writable object slot")
    return m.offset


cdef int _covers(type cls, names) except -1:
    """Refuse a class whose instances have object slots beyond ``names`` (they would be
    left empty): every slot of its MRO but ``__weakref__``/``__dict__`` must be written."""
    slots = set()
    for base in cls.__mro__:
        own = base.__dict__.get("__slots__", ())
        slots.update((own,) if isinstance(own, str) else own)
    slots -= {"__weakref__", "__dict__"}
    if slots != set(names):
        raise ValueError(f"{cls.__name__}'s slots {sorted(slots)} are not {sorted(names)}")
    return 0


cdef inline void _put(object o, Py_ssize_t offset, object v) noexcept:
    """Store ``v`` in the slot at ``offset`` of ``o`` (a new reference in, the old out)."""
    cdef PyObject** p = <PyObject**>((<char*><PyObject*>o) + offset)
    cdef PyObject* old = p[0]
    Py_INCREF(v)
    p[0] = <PyObject*>v
    Py_XDECREF(old)


cdef struct Field:
    int value       # index of the value (the layout's attribute) this signal packs
    int shift
    uint64_t mask
    double scale, offset, lo, hi
    int64_t raw_lo, raw_hi


cdef class NativePacker:
    """``pack(frame) -> BusMessage`` of one message (see the module docstring).

    Parameters
    ----------
    name : str
        The message's name (the counter's key).
    attrs : sequence of (str, bool)
        The typed frame's attributes in the layout's order, with whether each is a stroke
        index sent modulo ``wrap``.
    fields : sequence of tuples
        ``(value index, shift, mask, scale, offset, lo, hi, raw_lo, raw_hi)`` per payload
        signal in DBC order.
    frame_id, is_extended, length : int, bool, int
        The frame sent.
    e2e : bool
        Protected by E2E P01 at byte 0: ``counter_byte``, ``data_id``, the counters
        ``counters[name]`` and ``protect`` (``e2e_p01_protect``) as the generated packer's.
    message : type
        ``BusMessage``: the frame made is the one ``BusMessage(0.0, frame_id, is_extended,
        False, False, None, length, data)`` makes, its slots stored directly.
    fallback : callable
        The generated packer: what the values this one does not take are packed by.
    """

    cdef str name
    cdef tuple attrs
    cdef bint[MAX_FIELDS] wrap
    cdef int n_attrs, n_fields
    cdef Field[MAX_FIELDS] fields
    cdef object frame_id, is_extended
    cdef Py_ssize_t length
    cdef bint e2e
    cdef int counter_byte, counter_max, stroke_wrap
    cdef object data_id, counters, protect, message
    cdef Py_ssize_t[_N_MESSAGE_SLOTS + 1] message_slots
    cdef tuple message_values
    cdef readonly object fallback

    def __init__(self, str name, attrs, fields, frame_id, is_extended, int length, bint e2e,
                 int counter_byte, data_id, int counter_max, int stroke_wrap, counters,
                 protect, message, fallback):
        cdef int i
        if len(attrs) > MAX_FIELDS or len(fields) > MAX_FIELDS or not 0 < length <= 8:
            raise ValueError(f"{name}: not a plan the native packer takes")
        self.name = name
        self.attrs = tuple(a for a, _ in attrs)
        self.n_attrs = len(attrs)
        for i, (_, w) in enumerate(attrs):
            self.wrap[i] = w
        self.n_fields = len(fields)
        for i, (j, shift, mask, scale, off, lo, hi, raw_lo, raw_hi) in enumerate(fields):
            if not 0 <= j < self.n_attrs:
                raise ValueError(f"{name}: field {i} packs value {j} of {self.n_attrs}")
            if mask.bit_length() > MAX_EXACT_BITS or shift + mask.bit_length() > 64:
                raise ValueError(f"{name}: a signal wider than {MAX_EXACT_BITS} bits")
            self.fields[i].value = j
            self.fields[i].shift = shift
            self.fields[i].mask = mask
            self.fields[i].scale = scale
            self.fields[i].offset = off
            self.fields[i].lo = lo
            self.fields[i].hi = hi
            self.fields[i].raw_lo = raw_lo
            self.fields[i].raw_hi = raw_hi
        self.frame_id = frame_id
        self.is_extended = is_extended
        self.length = length
        self.e2e = e2e
        self.counter_byte = counter_byte
        self.data_id = data_id
        self.counter_max = counter_max
        self.stroke_wrap = stroke_wrap
        self.counters = counters
        self.protect = protect
        self.message = message
        fixed = {
            "timestamp": 0.0, "arbitration_id": frame_id, "is_extended_id": is_extended,
            "is_remote_frame": False, "is_error_frame": False, "channel": None,
            "dlc": length, "is_fd": False, "is_rx": True, "bitrate_switch": False,
            "error_state_indicator": False,
        }
        assert len(fixed) == _N_MESSAGE_SLOTS
        _covers(message, [*fixed, "data"])  # (a python-can with another slot: not taken)
        for i, slot in enumerate(fixed):
            self.message_slots[i] = _slot(message, slot)
        self.message_slots[_N_MESSAGE_SLOTS] = _slot(message, "data")
        self.message_values = tuple(fixed.values())
        self.fallback = fallback

    def __call__(self, frame):
        cdef double[MAX_FIELDS] values
        cdef int i
        cdef object v
        cdef type t
        cdef long long stroke
        cdef int overflow = 0
        cdef unsigned char* p
        cdef int c
        cdef double x, raw
        cdef int64_t r
        cdef uint64_t word = 0
        cdef Field* f
        cdef unsigned char[8] buf
        # As FrameLayout.to_signals: every attribute read, stroke indices reduced mod 2^16.
        for i in range(self.n_attrs):
            v = getattr(frame, <str>self.attrs[i])
            t = type(v)
            if t is float:
                if self.wrap[i]:
                    return self.fallback(frame)
                values[i] = <double>v
            elif t is int:
                stroke = PyLong_AsLongLongAndOverflow(v, &overflow)
                if overflow or not -_EXACT < stroke < _EXACT:
                    return self.fallback(frame)
                if self.wrap[i]:
                    stroke %= self.stroke_wrap  # (Python's %: never negative)
                values[i] = <double>stroke
            else:
                return self.fallback(frame)
        # ... then the fields in DBC order: round((value − offset) / scale), clipped.
        for i in range(self.n_fields):
            f = &self.fields[i]
            x = values[f.value]
            if not f.lo <= x <= f.hi:  # NaN included: the generated packer clamps or refuses
                return self.fallback(frame)
            raw = rint((x - f.offset) / f.scale)
            if raw < f.raw_lo:  # (clipped as a double: a cast beyond 2^63 is undefined)
                r = f.raw_lo
            elif raw > f.raw_hi:
                r = f.raw_hi
            else:
                r = <int64_t>raw
            word |= (<uint64_t>r & f.mask) << f.shift
        for i in range(self.length):
            buf[i] = (word >> (8 * i)) & 0xFF
        data = PyByteArray_FromStringAndSize(<char*>buf, self.length)
        if self.e2e:
            # The call without keywords increments the counter it finds (14 -> 0) before
            # the CRC: it is handed the one before the counter to send.
            c = self.counters[self.name]
            p = <unsigned char*>PyByteArray_AS_STRING(data)
            p[self.counter_byte] = (p[self.counter_byte] & 0xF0) | (
                c - 1 if c else self.counter_max
            )
            self.protect(data, self.data_id)
            self.counters[self.name] = 0 if c >= self.counter_max else c + 1
        # BusMessage(0.0, frame_id, is_extended, False, False, None, length, data): what
        # python-can's __init__ stores (a bytearray payload kept as it is), slot by slot.
        m = _new(self.message)
        for i in range(_N_MESSAGE_SLOTS):
            _put(m, self.message_slots[i], self.message_values[i])
        _put(m, self.message_slots[_N_MESSAGE_SLOTS], data)
        return m


_DECODED_SLOTS = ("name", "arbitration_id", "status", "signals", "counter", "timestamp",
                  "out_of_range", "value", "protected")  # what __call__ stores


cdef struct Signal:
    int shift
    uint64_t mask, sign
    bint linear, integral, int_scale, int_offset
    double scale, offset          # as doubles (float scale / offset)
    int64_t iscale, ioffset       # as integers (int scale / offset)
    double lo, hi


cdef class NativeDecoder:
    """``decode(word, arb, ctr, ts) -> DecodedFrame`` of one message: the decoder
    :func:`ecu.bus.codec._make_decoder` generates, in C — the same signals of the same
    types (cantools' identity, integer-linear or linear conversion), the same range
    verdict, the same typed frame and ``DecodedFrame``, each built as the generated code
    builds it (a new instance, its slots stored, no ``__init__``).

    Parameters
    ----------
    name : str
        The message's name.
    plan : sequence of tuples
        The message's decode plan: ``(signal, shift, mask, sign, scale, offset, linear,
        lo, hi, integral)`` per payload signal.
    layout : sequence of (str, int) or None
        The typed frame's attributes with the plan index of the signal each holds.
    frame_cls : type or None
        The typed frame's class (a frozen, slotted dataclass).
    decoded_cls : type
        ``DecodedFrame``.
    ok, out_of_range : DecodeStatus
        The two verdicts.
    e2e : bool
        The message is protected (``DecodedFrame.protected``).
    fallback : callable
        The generated decoder (kept for the tests to compare with; every plan this one
        takes it decodes itself).
    """

    cdef str name
    cdef int n, n_attrs
    cdef Signal[MAX_FIELDS] signals
    cdef tuple names
    cdef int[MAX_FIELDS] attr_index
    cdef Py_ssize_t[MAX_FIELDS] attr_slot
    cdef Py_ssize_t s_name, s_arb, s_status, s_signals, s_counter, s_ts, s_oor, s_value, s_prot
    cdef object frame_cls, decoded_cls, ok, oor, e2e
    cdef readonly object fallback

    def __init__(self, str name, plan, layout, frame_cls, decoded_cls, ok, out_of_range,
                 bint e2e, fallback):
        cdef int i
        cdef Signal* s
        if len(plan) > MAX_FIELDS or (layout is not None and len(layout) > MAX_FIELDS):
            raise ValueError(f"{name}: not a plan the native decoder takes")
        self.name = name
        self.n = len(plan)
        names = []
        for i, (sig, shift, mask, sign, scale, offset, linear, lo, hi, integral) in enumerate(plan):
            bits = mask.bit_length()
            if bits > MAX_EXACT_BITS or shift + bits > 64:
                raise ValueError(f"{name}.{sig}: wider than {MAX_EXACT_BITS} bits")
            # Every value an integer or double below 2^53: exact, and compared exactly.
            if abs(scale) * 2.0 ** bits + abs(offset) >= 2.0 ** 53:
                raise ValueError(f"{name}.{sig}: values beyond 2^53")
            s = &self.signals[i]
            s.shift = shift
            s.mask = mask
            s.sign = sign
            s.linear = linear
            s.integral = integral
            s.int_scale = type(scale) is int
            s.int_offset = type(offset) is int
            s.scale = scale
            s.offset = offset
            s.iscale = scale if s.int_scale else 0
            s.ioffset = offset if s.int_offset else 0
            s.lo = lo
            s.hi = hi
            names.append(sig)
        self.names = tuple(names)
        self.n_attrs = -1
        if layout is not None:
            self.n_attrs = len(layout)
            _covers(frame_cls, [attr for attr, _ in layout])
            for i, (attr, j) in enumerate(layout):
                if not 0 <= j < self.n:
                    raise ValueError(f"{name}.{attr}: signal {j} of {self.n}")
                self.attr_index[i] = j
                self.attr_slot[i] = _slot(frame_cls, attr)
        _covers(decoded_cls, _DECODED_SLOTS)
        self.s_name = _slot(decoded_cls, "name")
        self.s_arb = _slot(decoded_cls, "arbitration_id")
        self.s_status = _slot(decoded_cls, "status")
        self.s_signals = _slot(decoded_cls, "signals")
        self.s_counter = _slot(decoded_cls, "counter")
        self.s_ts = _slot(decoded_cls, "timestamp")
        self.s_oor = _slot(decoded_cls, "out_of_range")
        self.s_value = _slot(decoded_cls, "value")
        self.s_prot = _slot(decoded_cls, "protected")
        self.frame_cls = frame_cls
        self.decoded_cls = decoded_cls
        self.ok = ok
        self.oor = out_of_range
        self.e2e = bool(e2e)
        self.fallback = fallback

    def __call__(self, word, arb, ctr, ts):
        cdef uint64_t w = word
        cdef uint64_t r
        cdef int64_t v
        cdef int i
        cdef bint all_ok = True
        cdef bint[MAX_FIELDS] in_range
        cdef double x
        cdef Signal* s
        cdef object value
        cdef list values = [None] * self.n
        cdef dict signals = {}
        for i in range(self.n):
            s = &self.signals[i]
            r = (w >> s.shift) & s.mask
            v = <int64_t>r
            if s.sign:
                v = <int64_t>(r ^ s.sign) - <int64_t>s.sign
            if not s.linear:  # identity: the raw integer
                value = v
                x = <double>v
            elif s.int_scale and s.int_offset:  # integer-linear: an int
                v = v * s.iscale + s.ioffset
                value = v
                x = <double>v
            else:  # linear: raw · scale + offset, a float (an int when integral)
                if s.int_scale:
                    x = <double>(v * s.iscale) + s.offset
                else:
                    x = <double>v * s.scale + s.offset
                if s.integral:
                    v = <int64_t>x  # int(): towards zero
                    value = v
                    x = <double>v
                else:
                    value = x
            values[i] = value
            signals[self.names[i]] = value
            in_range[i] = s.lo <= x <= s.hi
            if not in_range[i]:
                all_ok = False
        if self.n_attrs >= 0:
            typed = _new(self.frame_cls)
            for i in range(self.n_attrs):
                _put(typed, self.attr_slot[i], values[self.attr_index[i]])
        else:
            typed = None
        o = _new(self.decoded_cls)
        _put(o, self.s_name, self.name)
        _put(o, self.s_arb, arb)
        if all_ok:
            _put(o, self.s_status, self.ok)
            _put(o, self.s_oor, ())
        else:
            _put(o, self.s_status, self.oor)
            _put(o, self.s_oor, tuple([self.names[i] for i in range(self.n) if not in_range[i]]))
        _put(o, self.s_signals, signals)
        _put(o, self.s_counter, ctr)
        _put(o, self.s_ts, ts)
        _put(o, self.s_value, typed)
        _put(o, self.s_prot, self.e2e)
        return o
