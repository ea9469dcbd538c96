"""A law step traced into one straight-line program: the third array namespace of the laws
written once (:mod:`ftsmc.law_ops`), whose values are not numbers but the steps that compute
them.

:class:`TraceOps` has the names of :class:`ftsmc.array_ops.ArrayOps`; a law step called with
it and with :class:`Value` arguments records every operation it does, in order, into a
:class:`Trace` (static single assignment: each operation a new value). numpy arrays of shape
``(N,)`` that the step reads (the stacked gains of :class:`ftsmc.ftsmc_step.LawConstants`, the
nominal model's parameters) become inputs of the trace, bound by reference; Python numbers
become literals. The trace is then one element's program, which :mod:`ftsmc.compiled.c_source`
writes as the body of a C loop over the ``N`` instances.

What makes the program the same floats as the numpy step, operation for operation:

* a branch of the law is ``xp.where`` (both sides computed, one kept), and a selection that
  the numpy step skips where no instance needs it (``if xp.count(mask):``, ``if xp.all(ok)``)
  is always taken here: ``where(mask, a, b)`` with ``mask`` false everywhere is ``b``, so
  taking it changes no value;
* a Python ``if`` on a traced value cannot be traced: :meth:`Value.__bool__` raises
  :class:`TraceError`, and the caller keeps the numpy step;
* every elementary function is the C library's, as :class:`ftsmc.elementary.Exact` is.

Controller core: the standard library and numpy only.
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["Trace", "TraceError", "TraceOps", "Value"]


class TraceError(TypeError):
    """The step does something a straight-line program cannot (a value-dependent ``if``, an
    operand of an unknown type, a numpy function without a traced form)."""


#: The numpy ufuncs a traced value takes (a model's ``f_b`` written with numpy), and the
#: operation each records.
_UFUNCS = {np.add: "add", np.subtract: "sub", np.multiply: "mul", np.true_divide: "div",
           np.negative: "neg", np.sin: "sin", np.cos: "cos", np.square: "square",
           np.absolute: "abs", np.less: "lt", np.less_equal: "le", np.greater: "gt",
           np.greater_equal: "ge", np.equal: "eq", np.not_equal: "ne",
           np.logical_and: "and", np.logical_or: "or", np.logical_not: "not",
           np.bitwise_and: "and", np.bitwise_or: "or", np.invert: "not", np.floor: "floor"}

#: Operations whose result is a boolean.
BOOLEAN_OPS = frozenset({"lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not", "isnan",
                         "isfinite"})


class Value:
    """One traced value: a handle to the trace's value number ``vid`` (a float, or a boolean
    where ``boolean``). numpy's in-place ``out=`` moves the handle to the new value, so the
    operations that read the old one keep reading it."""

    __slots__ = ("boolean", "trace", "vid")
    __array_priority__ = 1000

    def __init__(self, trace: Trace, vid: int, boolean: bool):
        self.trace, self.vid, self.boolean = trace, vid, boolean

    def __bool__(self):
        raise TraceError("a Python branch on a traced value (a law step branches with xp.where)")

    def __float__(self):
        raise TraceError("a traced value converted to a Python float")

    __hash__ = None  # == records an operation

    def __invert__(self):
        if not self.boolean:
            raise TraceError("~ of a traced float")
        return self.trace.op("not", self)

    def __array_function__(self, func, types, args, kwargs):
        if func is np.where and len(args) == 3 and not kwargs:
            return self.trace.op("where", *args)
        raise TraceError(f"numpy {func.__name__} has no traced form")

    def __array_ufunc__(self, ufunc, method, *inputs, out=None, **kwargs):
        name = _UFUNCS.get(ufunc)
        if method != "__call__" or name is None or kwargs:
            raise TraceError(f"numpy {ufunc.__name__}.{method} has no traced form")
        result = self.trace.op(name, *inputs)
        if out is None:
            return result
        (target,) = out
        if not isinstance(target, Value):
            raise TraceError("numpy out= into an array that is not traced")
        target.vid, target.boolean = result.vid, result.boolean
        return target


def _operator(name: str, reflected: bool = False):
    """``Value.__<op>__`` recording ``name`` (``reflected``: the other operand comes first)."""
    if reflected:
        def method(self, other):
            return self.trace.op(name, other, self)
    else:
        def method(self, other):
            return self.trace.op(name, self, other)
    method.__name__ = f"{'r' if reflected else ''}{name}"
    return method


# Python's operators on a traced value, each the operation numpy's would be.
for _dunder, _name in (("add", "add"), ("sub", "sub"), ("mul", "mul"), ("truediv", "div"),
                       ("and", "and"), ("or", "or")):
    setattr(Value, f"__{_dunder}__", _operator(_name))
    setattr(Value, f"__r{_dunder}__", _operator(_name, reflected=True))
for _dunder in ("lt", "le", "gt", "ge", "eq", "ne"):
    setattr(Value, f"__{_dunder}__", _operator(_dunder))


def _negative(self):
    return self.trace.op("neg", self)


Value.__neg__ = _negative


class Trace:
    """The program: ``ops[vid] = (name, operands)``, an operand being a value number, a
    literal ``("lit", float_or_bool)`` or an input ``("in", index)``.

    Inputs (:attr:`inputs`) are named arguments (:meth:`argument`) or numpy arrays of shape
    ``(n,)`` met as operands (held by reference, read where the program runs)."""

    def __init__(self, n: int):
        self.n = int(n)
        self.ops: list[tuple[str, tuple]] = []
        self.boolean: list[bool] = []
        #: The inputs in order: ``(name, array_or_None, boolean)``; None: an argument.
        self.inputs: list[tuple[str, np.ndarray | None, bool]] = []
        self._array_inputs: dict[int, int] = {}
        #: The array inputs whose elements are all the same bits (a gain every instance
        #: shares): read once per call, before the loop over the instances.
        self.uniform: set[int] = set()
        self._loads: dict[int, int] = {}

    def argument(self, name: str, boolean: bool = False) -> Value:
        """A new input, given at every call (a state, a measurement, the time)."""
        self.inputs.append((name, None, bool(boolean)))
        return self._new("input", (("in", len(self.inputs) - 1),), boolean)

    def _new(self, name: str, operands: tuple, boolean: bool) -> Value:
        self.ops.append((name, operands))
        self.boolean.append(bool(boolean))
        return Value(self, len(self.ops) - 1, boolean)

    def operand(self, v):
        """``v`` as an operand: a value's number, a literal, or an input for an array."""
        if isinstance(v, Value):
            if v.trace is not self:
                raise TraceError("a value of another trace")
            return v.vid, v.boolean
        if isinstance(v, (bool, np.bool_)):
            return ("lit", bool(v)), True
        if isinstance(v, numbers.Real) and not isinstance(v, np.ndarray):
            return ("lit", float(v)), False
        if isinstance(v, np.ndarray):
            if v.ndim == 0:
                return self.operand(v[()])
            if v.shape != (self.n,):
                raise TraceError(f"an array of shape {v.shape}, not ({self.n},)")
            boolean = v.dtype == np.bool_
            if not boolean and v.dtype != np.float64 or not v.flags.c_contiguous:
                raise TraceError(f"an array of dtype {v.dtype}, contiguous "
                                 f"{v.flags.c_contiguous}")
            index = self._array_inputs.get(id(v))
            if index is None:  # (the input holds v, so its id names no other array)
                self.inputs.append((f"array{len(self.inputs)}", v, bool(boolean)))
                index = self._array_inputs[id(v)] = len(self.inputs) - 1
                if _uniform(v):
                    self.uniform.add(index)
            load = self._loads.get(index)
            if load is None:
                load = self._loads[index] = self._new("input", (("in", index),), boolean).vid
            return load, boolean
        raise TraceError(f"an operand of type {type(v).__name__}")

    def op(self, name: str, *args) -> Value:
        operands, kinds = zip(*(self.operand(a) for a in args), strict=True)
        if name in ("and", "or") and not all(kinds):
            raise TraceError(f"{name} of a float")
        if name == "where":
            boolean = kinds[1] and kinds[2]
            if kinds[1] != kinds[2]:
                raise TraceError("where of a boolean and a float")
        elif name == "not" and not kinds[0]:
            boolean = True  # logical_not of a float: its == 0, as numpy's
        else:
            boolean = name in BOOLEAN_OPS
        return self._new(name, tuple(operands), boolean)


def _uniform(v: np.ndarray) -> bool:
    """Whether every element of ``v`` has the first one's bits (nan and -0.0 included)."""
    bits = v.view(np.uint8 if v.dtype == np.bool_ else np.int64)
    return bool((bits == bits[0]).all())


def _where(cond, a, b):
    trace = _trace_of(cond, a, b)
    if trace is None:  # nothing traced: a Python-level choice
        return a if cond else b
    return trace.op("where", cond, a, b)


def _trace_of(*values):
    for v in values:
        if isinstance(v, Value):
            return v.trace
    return None


def _unary(name):
    def fn(v):
        trace = _trace_of(v)
        if trace is None:
            raise TraceError(f"{name} of an untraced value")
        return trace.op(name, v)
    fn.__name__ = name
    return staticmethod(fn)


def _binary(name):
    def fn(a, b):
        trace = _trace_of(a, b)
        if trace is None:
            raise TraceError(f"{name} of untraced values")
        return trace.op(name, a, b)
    fn.__name__ = name
    return staticmethod(fn)


class TraceOps:
    """:class:`ftsmc.array_ops.ArrayOps`'s names on traced values, each the operation of the
    exact batch (``exact=True``): ``sign`` is ``sgn`` with ``sgn(nan) = 0``, ``sign_nan``
    numpy's (nan stays nan), ``minimum``/``maximum`` numpy's (nan propagates), ``clip`` as
    ``ArrayOps.clip``."""

    name = "trace"
    exact = True
    where = staticmethod(_where)
    abs = _unary("abs")
    minimum = _binary("minimum")
    maximum = _binary("maximum")
    sign = _unary("sgn")
    sign_nan = _unary("sign_nan")
    isnan = _unary("isnan")
    isfinite = _unary("isfinite")
    sin = _unary("sin")
    cos = _unary("cos")
    tanh = _unary("tanh")
    cosh = _unary("cosh")
    mod = _binary("mod")
    power = _binary("pow")
    logical_not = _unary("not")

    @staticmethod
    def count(v) -> int:
        """1: the selection it guards is taken (for a traced mask, whatever its values; see
        the module docstring)."""
        if isinstance(v, Value):
            return 1
        return int(np.count_nonzero(v))

    @staticmethod
    def all(v) -> bool:
        """False for a traced mask: the ``where`` it guards is taken."""
        if isinstance(v, Value):
            return False
        return bool(np.all(v))

    @staticmethod
    def pow2(a1, p1, a2, p2):
        return TraceOps.power(a1, p1), TraceOps.power(a2, p2)

    @staticmethod
    def pow3(a1, p1, a2, p2, a3, p3):
        return TraceOps.power(a1, p1), TraceOps.power(a2, p2), TraceOps.power(a3, p3)

    @staticmethod
    def tanh_n(*args):
        return tuple(TraceOps.tanh(a) for a in args)

    @staticmethod
    def clip(v, low, high):
        """``where(v < low, low, where(v > high, high, v))``, as ``ArrayOps.clip``."""
        return _where(v < low, low, _where(v > high, high, v))


def literal_value(operand) -> float | bool | None:
    """The literal an operand is, or None."""
    if isinstance(operand, tuple) and operand[0] == "lit":
        return operand[1]
    return None

