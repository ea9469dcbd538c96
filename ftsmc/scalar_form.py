"""A law module written once against an array namespace ``xp`` (:mod:`ftsmc.law_ops`), made as fast
on Python floats as code written for floats: :func:`specialise_for_floats`.

Called with ``xp = SCALAR`` the module's functions are already right on floats, but each
``xp.where`` / ``xp.abs`` / ``xp.count`` is a Python call (about 40 ns), and a law step makes
about fifty of them: half as much again as a law written for floats (3.0 against 2.0 us,
``scripts/law_forms_bench.py``). So the module's source is parsed once at import and its calls
of the namespace are rewritten, for the float copy only, into what they are on floats:
``xp.where(c, a, b)`` into ``(a if c else b)`` (which evaluates one side only, as a float law's
``if`` does), ``xp.count(m)`` and ``xp.all(m)`` into ``m``, ``xp.abs`` / ``xp.minimum`` /
``xp.maximum`` into the builtins ``abs`` / ``min`` / ``max``, ``xp.isnan(v)`` into ``v != v``,
``xp.logical_not(v)`` into ``not v``, ``xp.tanh`` / ``xp.cosh`` / ``xp.sin`` / ``xp.cos`` /
``xp.isfinite`` into :mod:`math`'s, ``xp.mod`` and ``xp.power`` into ``%`` and ``**``,
``xp.sign(v)`` and ``xp.clip(v, low, high)`` (``v`` a name) into their conditional expressions,
``xp.tanh_n(a, b, ...)`` into the tuple of ``math.tanh`` s and ``xp.pow3`` / ``xp.pow2`` into
the tuple of ``a ** p`` s. A float ``**`` raises ``OverflowError`` where :meth:`ScalarOps.power`
gives ``inf``: the caller then reruns the step (a pure function of its arguments) with the
module's own functions and ``SCALAR``, which gives the ``inf``
(:meth:`ftsmc.laws.FTSMCLaw.compute`,
:meth:`ftsmc.swingup.SwingUpSupervisor.compute_cart_pole`). Every other ``xp.name`` stays a call
of :data:`ftsmc.law_ops.SCALAR`. The rewritten calls compute exactly what
:class:`ftsmc.law_ops.ScalarOps` computes (``tests/test_law_once.py`` runs both on the same
inputs and compares the floats bit for bit), so the law exists once, in the module's source;
compiling the copy takes milliseconds per process, with no cache.

Controller core: the standard library only.
"""

from __future__ import annotations

import ast
import copy
import math
from pathlib import Path
from types import ModuleType

__all__ = ["specialise_for_floats"]

#: ``xp.<name>`` -> the builtin or :mod:`math` function it is on floats.
_SAME_CALL = {"abs": ("abs",), "minimum": ("min",), "maximum": ("max",),
              "tanh": ("math", "tanh"), "cosh": ("math", "cosh"), "sin": ("math", "sin"),
              "cos": ("math", "cos"),
              "isfinite": ("math", "isfinite")}


def _name(path: tuple[str, ...]) -> ast.expr:
    node: ast.expr = ast.Name(id=path[0], ctx=ast.Load())
    for attr in path[1:]:
        node = ast.Attribute(value=node, attr=attr, ctx=ast.Load())
    return node


def _sgn_expression(v: ast.Name) -> ast.expr:
    """``1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)`` (``sgn(0) = sgn(nan) = 0``)."""
    def compare(op: ast.cmpop) -> ast.expr:
        return ast.Compare(left=v, ops=[op], comparators=[ast.Constant(0.0)])
    return ast.IfExp(test=compare(ast.Gt()), body=ast.Constant(1.0),
                     orelse=ast.IfExp(test=compare(ast.Lt()), body=ast.Constant(-1.0),
                                      orelse=ast.Constant(0.0)))


def _clip_expression(v: ast.Name, low: ast.expr, high: ast.expr) -> ast.expr:
    """``low if v < low else (high if v > high else v)`` (``ScalarOps.clip``)."""
    return ast.IfExp(test=ast.Compare(left=v, ops=[ast.Lt()], comparators=[low]), body=low,
                     orelse=ast.IfExp(test=ast.Compare(left=v, ops=[ast.Gt()],
                                                       comparators=[high]),
                                      body=high, orelse=v))


def _expression_functions(tree: ast.Module) -> dict[str, ast.FunctionDef]:
    """The module's functions whose body is one ``return`` of an expression (a docstring
    aside): their calls with names or constants as arguments are written in place."""
    out = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and not node.args.kwonlyargs:
            body = [b for b in node.body if not (isinstance(b, ast.Expr)
                                                 and isinstance(b.value, ast.Constant))]
            if len(body) == 1 and isinstance(body[0], ast.Return) and body[0].value is not None:
                out[node.name] = node
    return out


class _Substitute(ast.NodeTransformer):
    """A function's return expression with its parameters replaced by the call's arguments."""

    def __init__(self, arguments: dict[str, ast.expr]):
        self.arguments = arguments

    def visit_Name(self, node: ast.Name) -> ast.AST:
        value = self.arguments.get(node.id)
        return copy.deepcopy(value) if value is not None else node


class _Inline(ast.NodeTransformer):
    """Rewrites the calls ``xp.<op>(...)`` that have a float form of their own, and the calls
    of the module's one-expression functions (:func:`_expression_functions`)."""

    def __init__(self, functions: dict[str, ast.FunctionDef] | None = None):
        self.functions = functions or {}

    def _written_in_place(self, node: ast.Call) -> ast.expr | None:
        fn = self.functions.get(node.func.id) if isinstance(node.func, ast.Name) else None
        if fn is None or node.keywords or len(node.args) != len(fn.args.args) or not all(
                isinstance(a, ast.Name | ast.Constant) for a in node.args):
            return None
        arguments = {p.arg: a for p, a in zip(fn.args.args, node.args, strict=True)}
        expression = _Substitute(arguments).visit(copy.deepcopy(fn.body[-1].value))
        return self.visit(expression)

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        in_place = self._written_in_place(node)
        if in_place is not None:
            return in_place
        func = node.func
        if not (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name)
                and func.value.id == "xp") or node.keywords:
            return node
        op, args = func.attr, node.args
        if op == "where" and len(args) == 3:
            return ast.IfExp(test=args[0], body=args[1], orelse=args[2])
        if op in ("count", "all") and len(args) == 1:
            return args[0]
        if op == "isnan" and len(args) == 1 and isinstance(args[0], ast.Name):
            return ast.Compare(left=args[0], ops=[ast.NotEq()], comparators=[args[0]])
        if op == "logical_not" and len(args) == 1:
            return ast.UnaryOp(op=ast.Not(), operand=args[0])
        if op in ("sign", "sign_nan") and len(args) == 1 and isinstance(args[0], ast.Name):
            return _sgn_expression(args[0])
        if op in ("pow2", "pow3") and len(args) in (4, 6):
            return ast.Tuple(elts=[ast.BinOp(left=args[i], op=ast.Pow(), right=args[i + 1])
                                   for i in range(0, len(args), 2)], ctx=ast.Load())
        if op == "clip" and len(args) == 3 and all(isinstance(a, ast.Name | ast.Constant
                                                                 | ast.Attribute | ast.UnaryOp)
                                                      for a in args) \
                and isinstance(args[0], ast.Name):
            return _clip_expression(*args)
        if op in ("power", "mod") and len(args) == 2:
            return ast.BinOp(left=args[0], op=ast.Pow() if op == "power" else ast.Mod(),
                             right=args[1])
        if op == "tanh_n":
            return ast.Tuple(elts=[ast.Call(func=_name(("math", "tanh")), args=[a],
                                            keywords=[]) for a in args], ctx=ast.Load())
        if op in _SAME_CALL:
            return ast.Call(func=_name(_SAME_CALL[op]), args=args, keywords=[])
        return node


def _float_tree(module: ModuleType) -> ast.Module:
    """The module's source with the namespace calls inlined for floats."""
    # (the file itself, not inspect.getsource: importing inspect costs 13 ms per process)
    tree = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
    tree = _Inline(_expression_functions(tree)).visit(tree)
    return ast.fix_missing_locations(tree)


def float_module_source(module: ModuleType) -> str:
    """The source of a module holding the float copy of every function of ``module`` (what
    :func:`specialise_for_floats` compiles), importing the other names they use from
    ``module``: written once into a file by ``scripts/write_float_steps.py``, so that no process
    pays the parse and compile (23 + 41 ms for the law and the supervisor, measured under
    load); ``tests/test_law_once.py`` checks the file against this function."""
    tree = _float_tree(module)
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    defined = {f.name for f in functions}
    used = {n.id for f in functions for n in ast.walk(f)
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    imported = sorted(n for n in used - defined if n in vars(module) and n != "math")
    name = module.__name__.rsplit(".", 1)[-1]
    lines = [f'"""Generated from ``ftsmc/{name}.py`` by ``scripts/write_float_steps.py``: the',
             "float copy of its functions, the namespace calls inlined (:mod:`ftsmc.scalar_form`). "
             "Do not edit;",
             'regenerate (tests/test_law_once.py checks it is current)."""',
             "# ruff: noqa", "", "import math", ""]
    if imported:
        lines.append(f"from .{name} import {', '.join(imported)}")
    lines.append("")
    for f in functions:
        lines += ["", ast.unparse(f), ""]
    return "\n".join(lines).rstrip() + "\n"


def specialise_for_floats(module: ModuleType, names: tuple[str, ...]) -> dict[str, object]:
    """The functions ``names`` of ``module``, compiled from its source with the namespace calls
    inlined for floats (module docstring); they still take ``xp`` (pass
    :data:`ftsmc.law_ops.SCALAR`), and call one another's float copies."""
    tree = _float_tree(module)
    namespace = dict(vars(module))
    namespace.update(math=math, __name__=f"{module.__name__}[floats]")
    exec(compile(tree, f"{module.__file__} [floats]", "exec"), namespace)  # noqa: S102
    return {name: namespace[name] for name in names}

