"""A :class:`ftsmc.compiled.trace.Trace` written as a C function: one loop over the ``N``
instances whose body is the trace, operation for operation.

The function is ``void step(long n, void *const *ins, const long *strides, double *out_f,
unsigned char *out_b)``: input ``j`` of element ``i`` is ``ins[j][i * strides[j]]`` (a stride of
0 broadcasts one number; an argument is doubles, a boolean one 0 or 1, a boolean array of the
trace bytes), float output ``m`` goes to ``out_f[m * n + i]`` (a boolean one as 0.0 or 1.0)
and boolean output ``m`` to ``out_b[m * n + i]``.

Where a value is used only on one side of ``where(c, ...)`` (through any chain of uses), it is
computed inside ``if (c)``: the swing-up's energy pumping is not computed for an instance that
balances, nor its law for one that swings. The values kept are the same. (Computing cheap
groups unconditionally instead, to spare the branches, made the supervisor's step 1.3-1.9x
slower here: an unguarded group makes whatever it reads unguarded too.) A gain that every
instance shares (an input array whose elements have the same bits) is read once, before the
loop.

Why the floats are the exact batch's (:class:`ftsmc.array_ops.ArrayOps`, ``exact=True``):
``+ - * /`` are IEEE double on both sides (compiled with ``-ffp-contract=off``: no fused
multiply-add), the elementary functions are calls to the C library (``-fno-builtin``: the
compiler does not replace ``pow(x, 2.0)`` or fold a call), and the few helpers below are
numpy's definitions, written out: ``minimum``/``maximum`` propagate a nan, ``sign`` of a nan is
nan where numpy's is meant (``sign_nan``) and 0 in ``sgn``, ``mod`` takes the divisor's sign as
Python's ``%`` and numpy's ``mod`` do.
"""

from __future__ import annotations

import math

from .trace import Trace, literal_value

__all__ = ["c_source", "c_struct"]

_PRELUDE = r"""
#include <math.h>

static inline double np_minimum(double a, double b)
{ return __builtin_isnan(a) ? a : (a < b ? a : b); }
static inline double np_maximum(double a, double b)
{ return __builtin_isnan(a) ? a : (a > b ? a : b); }
static inline double sgn(double v) { return v > 0.0 ? 1.0 : (v < 0.0 ? -1.0 : 0.0); }
static inline double sign_nan(double v) { return __builtin_isnan(v) ? v : sgn(v); }
static inline double py_mod(double a, double b)
{
    double m = fmod(a, b);
    if (b == 0.0) return m;
    if (m != 0.0) { if ((b < 0.0) != (m < 0.0)) m += b; }
    else m = __builtin_copysign(0.0, b);
    return m;
}
"""

_BINARY = {"add": "({a} + {b})", "sub": "({a} - {b})", "mul": "({a} * {b})",
           "div": "({a} / {b})", "lt": "({a} < {b})", "le": "({a} <= {b})",
           "gt": "({a} > {b})", "ge": "({a} >= {b})", "eq": "({a} == {b})",
           "ne": "({a} != {b})", "and": "({a} & {b})", "or": "({a} | {b})",
           "minimum": "np_minimum({a}, {b})", "maximum": "np_maximum({a}, {b})",
           "pow": "pow({a}, {b})", "mod": "py_mod({a}, {b})"}
_UNARY = {"neg": "(-{a})", "abs": "__builtin_fabs({a})", "square": "({a} * {a})",
          "sgn": "sgn({a})", "sign_nan": "sign_nan({a})", "isnan": "__builtin_isnan({a})",
          "isfinite": "__builtin_isfinite({a})", "sin": "sin({a})", "cos": "cos({a})",
          "tanh": "tanh({a})", "cosh": "cosh({a})", "floor": "__builtin_floor({a})"}


def c_struct(fields, name: str) -> str:
    """A C ``typedef struct`` called ``name`` with a member per ``(C type, name, what)`` of
    ``fields``, ``what`` as its comment: the C side of a context whose ctypes twin is written
    from the same list, so that the two layouts cannot drift apart."""
    lines = ["typedef struct {"]
    for ctype, member, what in fields:
        gap = "" if ctype.endswith("*") else " "
        comment = f"  /* {what} */" if what else ""
        lines.append(f"    {ctype}{gap}{member};{comment}")
    return "\n".join([*lines, f"}} {name};"])


def ctypes_fields(fields) -> list[tuple[str, type]]:
    """The ``_fields_`` of the ctypes twin of :func:`c_struct`'s struct for the same ``fields``:
    ``long`` and ``double`` as themselves, every pointer and function pointer (a type ending
    in ``*`` or ``_fn``) as ``c_void_p``, which the Python side sets to an address."""
    import ctypes

    scalars = {"long": ctypes.c_long, "double": ctypes.c_double}
    return [(member, ctypes.c_void_p if ctype.endswith(("*", "_fn")) else scalars[ctype])
            for ctype, member, _what in fields]


def _literal(value, boolean: bool) -> str:
    if boolean:
        return "1" if value else "0"
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "(-HUGE_VAL)"
    return f"({value.hex()})"  # exact: C99 hexadecimal floating constant


def _needed(trace: Trace, roots: list) -> list[int]:
    """The value numbers the outputs depend on, in program order."""
    seen, stack = set(), [r for r in roots if isinstance(r, int)]
    while stack:
        vid = stack.pop()
        if vid in seen:
            continue
        seen.add(vid)
        stack.extend(o for o in trace.ops[vid][1] if isinstance(o, int))
    return sorted(seen)


def c_source(trace: Trace, float_outputs: list, bool_outputs: list,
             name: str = "step") -> str:
    """The C source of ``trace``'s loop, writing ``float_outputs`` and ``bool_outputs``
    (values, literals or arrays of the trace, in order)."""
    f_ops = [trace.operand(v) for v in float_outputs]
    b_ops = [trace.operand(v) for v in bool_outputs]
    if not all(boolean for _, boolean in b_ops):
        raise TypeError("a float among the boolean outputs")

    def ref(operand, boolean):
        lit = literal_value(operand)
        if lit is not None:
            return _literal(lit, boolean)
        return f"v{operand}"

    lines = [_PRELUDE,
             f"void {name}(long n, void *const *ins, const long *strides, double *out_f, "
             "unsigned char *out_b)", "{"]
    for j, (_name, array, boolean) in enumerate(trace.inputs):
        # an argument is given as doubles (a boolean one as 0 or 1), a boolean array as bytes
        ctype = "unsigned char" if boolean and array is not None else "double"
        lines.append(f"    const {ctype} *in{j} = (const {ctype} *)ins[{j}]; "
                     f"const long st{j} = strides[{j}];")
    roots = [o for o, _ in f_ops + b_ops if isinstance(o, int)]
    needed = _needed(trace, roots)
    # the loads of uniform arrays (one value for every instance) before the loop
    hoisted = {vid for vid in needed if trace.ops[vid][0] == "input"
               and trace.ops[vid][1][0][1] in trace.uniform}
    for vid in sorted(hoisted):
        j = trace.ops[vid][1][0][1]
        ctype = "int" if trace.boolean[vid] else "double"
        lines.append(f"    const {ctype} v{vid} = in{j}[0];")
    needed = [vid for vid in needed if vid not in hoisted]
    lines.append("    for (long i = 0; i < n; ++i) {")
    guards = _guards(trace, needed, roots)
    guarded = [v for v in needed if guards[v]]
    for ctype in ("double", "int"):
        names = [f"v{v} = 0" for v in guarded if trace.boolean[v] == (ctype == "int")]
        for at in range(0, len(names), 12):
            lines.append(f"        {ctype} {', '.join(names[at:at + 12])};")
    open_guard = ()
    for vid in _schedule(trace, needed, guards, hoisted):
        guard = guards[vid]
        if guard != open_guard:
            if open_guard:
                lines.append("        }")
            if guard:
                lines.append("        if (" + " && ".join(
                    f"v{c}" if polarity else f"!v{c}" for c, polarity in guard) + ") {")
            open_guard = guard
        expr = _expression(trace, vid, ref)
        if guard:
            lines.append(f"            v{vid} = {expr};")
        else:
            ctype = "int" if trace.boolean[vid] else "double"
            lines.append(f"        const {ctype} v{vid} = {expr};")
    if open_guard:
        lines.append("        }")
    for m, (operand, boolean) in enumerate(f_ops):
        lines.append(f"        out_f[{m} * n + i] = (double)({ref(operand, boolean)});")
    for m, (operand, boolean) in enumerate(b_ops):
        lines.append(f"        out_b[{m} * n + i] = (unsigned char)({ref(operand, boolean)});")
    lines += ["    }", "}", ""]
    return "\n".join(lines)


#: The most conditions a value's guard keeps (any subset of them is a guard too).
MAX_GUARD = 3


def _guards(trace: Trace, needed: list[int], roots: list[int]) -> dict[int, tuple]:
    """For each needed value, conditions under which alone it is used: ``((c, True), ...)``
    where every use of it is on the kept side of ``where(c, ...)`` (``False``: of the
    discarded side), through any chain of uses. A value is computed only where its guard
    holds; the guard of an operand is never stronger than its user's, so whatever a computed
    value reads is computed. (A condition that was not computed reads 0: then nothing that
    depends on it is needed.)"""
    guard: dict[int, frozenset] = {r: frozenset() for r in roots}
    for vid in reversed(needed):
        g = guard[vid]
        op, operands = trace.ops[vid]
        for pos, o in enumerate(operands):
            if not isinstance(o, int):
                continue
            use = g
            if op == "where" and pos > 0 and isinstance(operands[0], int) \
                    and len(g) < MAX_GUARD:
                use = g | {(operands[0], pos == 1)}
            guard[o] = use if o not in guard else guard[o] & use
    return {v: tuple(sorted(guard[v])) for v in needed}


def _schedule(trace: Trace, needed: list[int], guards: dict[int, tuple],
              before: set[int]) -> list[int]:
    """``needed`` in an order where every value follows its operands and the conditions of its
    guard (a condition is often computed after a value it selects: the step computes both
    sides first); ``before`` are computed before the loop."""
    order: list[int] = []
    done: set[int] = set(before)
    for root in needed:
        stack = [(root, False)]
        while stack:
            vid, expanded = stack.pop()
            if vid in done:
                continue
            if expanded:
                done.add(vid)
                order.append(vid)
                continue
            stack.append((vid, True))
            deps = [o for o in trace.ops[vid][1] if isinstance(o, int)]
            deps += [c for c, _ in guards[vid]]
            stack.extend((d, False) for d in reversed(deps) if d not in done)
    return order


def _expression(trace: Trace, vid: int, ref) -> str:
    """The C expression of value ``vid``."""
    op, operands = trace.ops[vid]
    boolean = trace.boolean[vid]
    if op == "input":
        j = operands[0][1]
        expr = f"in{j}[i * st{j}]"
        if boolean and trace.inputs[j][1] is None:
            expr = f"({expr} != 0.0)"
        return expr
    args = [ref(o, _is_boolean(trace, o)) for o in operands]
    if op == "where":
        expr = f"({args[0]} ? {args[1]} : {args[2]})"
    elif op == "not":
        expr = f"(!{args[0]})" if _is_boolean(trace, operands[0]) else f"({args[0]} == 0.0)"
    elif op in _BINARY:
        expr = _BINARY[op].format(a=args[0], b=args[1])
    elif op in _UNARY:
        expr = _UNARY[op].format(a=args[0])
    else:  # pragma: no cover - every recorded operation has a form above
        raise TypeError(f"no C form for {op}")
    return expr


def _is_boolean(trace: Trace, operand) -> bool:
    if isinstance(operand, int):
        return trace.boolean[operand]
    return isinstance(literal_value(operand), bool)
