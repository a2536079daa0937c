"""Parse, check and translate the expression strings given to ``generate_model``.

An expression is a Python expression over the state ``x[0] .. x[n-1]``, the time ``t`` (certificates
and controllers only), the parameters of its group and a fixed set of NumPy-style functions
(``sin``, ``arctan2``, ``norm`` ...). :func:`parse_expression` parses it with :mod:`ast`, walks
every node against a whitelist and returns a translated tree in which each function is its
``jax.numpy`` counterpart (``norm`` -> ``jnp.linalg.norm``, a list argument -> ``jnp.array``).
Anything else is a :class:`CodegenError` that names the field, the expression and the position.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "CodegenError",
    "FUNCTIONS",
    "CONSTANTS",
    "Param",
    "ParsedExpression",
    "parse_expression",
]


class CodegenError(ValueError):
    """A model description that ``generate_model`` cannot turn into code.

    Attributes: ``field`` (which input, e.g. ``"barrier_funcs[1]"``), ``reason``, ``expression``
    (the offending text or ``None``), ``lineno`` / ``col`` (1-based position in the expression, or
    ``None``) and ``end_col``.
    """

    def __init__(
        self,
        field: str,
        reason: str,
        expression: str | None = None,
        lineno: int | None = None,
        col: int | None = None,
        end_col: int | None = None,
        hint: str | None = None,
    ):
        self.field = field
        self.reason = reason
        self.expression = expression
        self.lineno = lineno
        self.col = col
        self.end_col = end_col
        self.hint = hint
        super().__init__(self._message())

    def _message(self) -> str:
        where = ""
        if self.col is not None:
            where = f" (line {self.lineno or 1}, column {self.col})"
        text = f"{self.field}: {self.reason}{where}"
        if self.expression is not None:
            lines = self.expression.splitlines() or [""]
            line = lines[(self.lineno or 1) - 1] if (self.lineno or 1) <= len(lines) else ""
            text += f"\n    {line}"
            if self.col is not None:
                width = max(1, (self.end_col or self.col + 1) - self.col)
                text += "\n    " + " " * (self.col - 1) + "^" * width
        if self.hint:
            text += f"\n{self.hint}"
        return text


# name -> (jax.numpy attribute path, min args, max args or None for any)
FUNCTIONS: dict[str, tuple[str, int, int | None]] = {
    "sin": ("sin", 1, 1),
    "cos": ("cos", 1, 1),
    "tan": ("tan", 1, 1),
    "arcsin": ("arcsin", 1, 1),
    "arccos": ("arccos", 1, 1),
    "arctan": ("arctan", 1, 1),
    "asin": ("arcsin", 1, 1),
    "acos": ("arccos", 1, 1),
    "atan": ("arctan", 1, 1),
    "arctan2": ("arctan2", 2, 2),
    "atan2": ("arctan2", 2, 2),
    "sinh": ("sinh", 1, 1),
    "cosh": ("cosh", 1, 1),
    "tanh": ("tanh", 1, 1),
    "arcsinh": ("arcsinh", 1, 1),
    "arccosh": ("arccosh", 1, 1),
    "arctanh": ("arctanh", 1, 1),
    "exp": ("exp", 1, 1),
    "expm1": ("expm1", 1, 1),
    "log": ("log", 1, 1),
    "log1p": ("log1p", 1, 1),
    "log2": ("log2", 1, 1),
    "log10": ("log10", 1, 1),
    "sqrt": ("sqrt", 1, 1),
    "cbrt": ("cbrt", 1, 1),
    "square": ("square", 1, 1),
    "abs": ("abs", 1, 1),
    "absolute": ("abs", 1, 1),
    "sign": ("sign", 1, 1),
    "floor": ("floor", 1, 1),
    "ceil": ("ceil", 1, 1),
    "minimum": ("minimum", 2, 2),
    "maximum": ("maximum", 2, 2),
    "min": ("minimum", 2, 2),
    "max": ("maximum", 2, 2),
    "clip": ("clip", 3, 3),
    "where": ("where", 3, 3),
    "hypot": ("hypot", 2, 2),
    "power": ("power", 2, 2),
    "pow": ("power", 2, 2),
    "mod": ("mod", 2, 2),
    "logaddexp": ("logaddexp", 2, 2),
    "sinc": ("sinc", 1, 1),
    "deg2rad": ("deg2rad", 1, 1),
    "rad2deg": ("rad2deg", 1, 1),
    "heaviside": ("heaviside", 2, 2),
    "logical_and": ("logical_and", 2, 2),
    "logical_or": ("logical_or", 2, 2),
    "logical_not": ("logical_not", 1, 1),
    "norm": ("linalg.norm", 1, 1),
    "dot": ("dot", 2, 2),
    "sum": ("sum", 1, 1),
    "array": ("array", 1, 1),
}

CONSTANTS: dict[str, str] = {"pi": "pi", "e": "e", "inf": "inf"}

# Prefixes a user may write in front of a function (``np.sin``): stripped before lookup.
_MODULE_PREFIXES = (
    "jax.numpy.linalg.",
    "jnp.linalg.",
    "np.linalg.",
    "numpy.linalg.",
    "jax.numpy.",
    "jnp.",
    "np.",
    "numpy.",
    "math.",
)

_BINOPS = (ast.Add, ast.Sub, ast.Mult, ast.Div, ast.FloorDiv, ast.Mod, ast.Pow, ast.MatMult)
_UNARY = (ast.USub, ast.UAdd)
_COMPARE = (ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.Eq, ast.NotEq)

# Names the generated code uses itself; a parameter may not take them.
RESERVED = frozenset(
    {
        "x",
        "t",
        "jnp",
        "dtype",
        "f",
        "g",
        "u_nom",
        "h",
        "dynamics",
        "controller",
        "Array",
        "Certificate",
        "Controller",
        "Dynamics",
        "certificate_package",
        "STATE_DIM",
        "CONTROL_DIM",
    }
)

PARAM_TYPES = ("float", "int", "Array")


@dataclass(frozen=True)
class Param:
    """One typed parameter of a generated factory (``"kp: float": 1.0``)."""

    name: str
    type: str  # one of PARAM_TYPES
    default: Any  # float | int | tuple (nested) | None (required)

    @property
    def shape(self) -> tuple[int, ...] | None:
        """Shape of the default value (``()`` for scalars, ``None`` when unknown)."""
        if self.type != "Array":
            return ()
        if self.default is None:
            return None
        shape: list[int] = []
        value = self.default
        while isinstance(value, tuple):
            shape.append(len(value))
            value = value[0] if value else None
        return tuple(shape)


@dataclass(frozen=True)
class ParsedExpression:
    """A checked expression: its text, the translated tree and the names it uses."""

    text: str  # the expression as given (stripped)
    normalized: str  # the user's expression re-printed by ast.unparse (for docstrings)
    tree: ast.expr  # translated: jnp.* calls, ready for ast.unparse
    components: tuple[ast.expr, ...] | None  # for a top-level list/tuple: its elements
    spans: tuple[tuple[int, int, int | None], ...]  # (lineno, col, end_col) per component
    params_used: frozenset[str] = field(default_factory=frozenset)
    uses_t: bool = False

    def error(self, field_name: str, reason: str, index: int | None = None) -> CodegenError:
        """A CodegenError pointing at component ``index`` (or the whole expression)."""
        if index is None:
            return CodegenError(field_name, reason, self.text)
        lineno, col, end_col = self.spans[index]
        return CodegenError(field_name, reason, self.text, lineno, col, end_col)


def _qualified(node: ast.expr) -> str | None:
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return None


def _jnp(path: str) -> ast.expr:
    node: ast.expr = ast.Name(id="jnp", ctx=ast.Load())
    for part in path.split("."):
        node = ast.Attribute(value=node, attr=part, ctx=ast.Load())
    return node


class _Checker:
    """Walks one parsed expression; raises CodegenError at the first forbidden node."""

    def __init__(
        self,
        field_name: str,
        text: str,
        n_states: int | None,
        params: dict[str, Param],
        allow_t: bool,
    ):
        self.field = field_name
        self.text = text
        self.n = n_states
        self.params = params
        self.allow_t = allow_t
        self.used: set[str] = set()
        self.uses_t = False

    def fail(self, node: ast.AST, reason: str, hint: str | None = None) -> CodegenError:
        lineno = getattr(node, "lineno", 1)
        col = getattr(node, "col_offset", 0) + 1
        end = getattr(node, "end_col_offset", None)
        end_lineno = getattr(node, "end_lineno", lineno)
        end_col = end + 1 if end is not None and end_lineno == lineno else None
        return CodegenError(self.field, reason, self.text, lineno, col, end_col, hint)

    def known_names(self) -> str:
        names = ["x[0]" if self.n is None else f"x[0]..x[{self.n - 1}]"]
        if self.allow_t:
            names.append("t")
        names += list(self.params)
        return (
            "names allowed here: "
            + ", ".join(names)
            + "; functions: "
            + ", ".join(sorted(FUNCTIONS))
            + "; constants: "
            + ", ".join(sorted(CONSTANTS))
        )

    def visit(self, node: ast.expr, in_call: bool = False) -> ast.expr:
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise self.fail(node, f"only numbers may appear as constants, got {node.value!r}")
            return ast.Constant(value=node.value)
        if isinstance(node, ast.Name):
            return self.visit_name(node)
        if isinstance(node, ast.Attribute):
            name = _qualified(node)
            if name is not None:
                for prefix in _MODULE_PREFIXES:
                    if name.startswith(prefix) and name[len(prefix) :] in CONSTANTS:
                        return _jnp(CONSTANTS[name[len(prefix) :]])
            raise self.fail(node, f"unknown name {ast.unparse(node)!r}", self.known_names())
        if isinstance(node, ast.Subscript):
            return self.visit_subscript(node)
        if isinstance(node, ast.BinOp):
            if not isinstance(node.op, _BINOPS):
                raise self.fail(node, f"operator {type(node.op).__name__} is not supported")
            return ast.BinOp(left=self.visit(node.left), op=node.op, right=self.visit(node.right))
        if isinstance(node, ast.UnaryOp):
            if not isinstance(node.op, _UNARY):
                raise self.fail(
                    node,
                    f"operator {type(node.op).__name__} is not supported",
                    "use logical_not(...) for a traced 'not'",
                )
            return ast.UnaryOp(op=node.op, operand=self.visit(node.operand))
        if isinstance(node, ast.Compare):
            if len(node.ops) != 1 or not isinstance(node.ops[0], _COMPARE):
                raise self.fail(
                    node,
                    "only single comparisons (<, <=, >, >=, ==, !=) are supported",
                    "combine them with logical_and(...)",
                )
            return ast.Compare(
                left=self.visit(node.left),
                ops=node.ops,
                comparators=[self.visit(node.comparators[0])],
            )
        if isinstance(node, ast.Call):
            return self.visit_call(node)
        if isinstance(node, ast.List | ast.Tuple):
            if not in_call:
                raise self.fail(
                    node,
                    "a list is only allowed as a function argument "
                    "(e.g. norm([a, b])) or as the whole expression",
                )
            elts = [self.visit(e, in_call=True) for e in node.elts]
            if not elts:
                raise self.fail(node, "empty list")
            return ast.Call(
                func=_jnp("array"), args=[ast.List(elts=elts, ctx=ast.Load())], keywords=[]
            )
        if isinstance(node, ast.BoolOp):
            raise self.fail(
                node,
                "'and' / 'or' cannot be traced by JAX",
                "use logical_and(...) / logical_or(...)",
            )
        if isinstance(node, ast.IfExp):
            raise self.fail(node, "'a if c else b' cannot be traced by JAX", "use where(c, a, b)")
        raise self.fail(node, f"{type(node).__name__} expressions are not supported")

    def visit_name(self, node: ast.Name) -> ast.expr:
        name = node.id
        if name == "x":
            return ast.Name(id="x", ctx=ast.Load())
        if name == "t":
            if not self.allow_t:
                raise self.fail(node, "the time t is not available here (dynamics are f(x), g(x))")
            self.uses_t = True
            return ast.Name(id="t", ctx=ast.Load())
        if name in self.params:
            self.used.add(name)
            return ast.Name(id=name, ctx=ast.Load())
        if name in CONSTANTS:
            return _jnp(CONSTANTS[name])
        if name in FUNCTIONS:
            raise self.fail(node, f"function {name!r} used without calling it")
        raise self.fail(node, f"unknown name {name!r}", self.known_names())

    def visit_subscript(self, node: ast.Subscript) -> ast.expr:
        base = node.value
        if not isinstance(base, ast.Name) or not (
            base.id == "x" or (base.id in self.params and self.params[base.id].type == "Array")
        ):
            raise self.fail(node, "only the state x (or an Array parameter) may be indexed")
        index = node.slice
        value = _literal_int(index)
        if value is None:
            raise self.fail(
                index, f"index of {base.id} must be a literal integer, got {ast.unparse(index)!r}"
            )
        if base.id == "x":
            size = self.n
            label = "state index"
        else:
            self.used.add(base.id)
            shape = self.params[base.id].shape
            size = shape[0] if shape else None
            label = f"index of parameter {base.id}"
        if value < 0 or (size is not None and value >= size):
            allowed = f"0..{size - 1}" if size is not None else ">= 0"
            raise self.fail(node, f"{label} {value} is out of range (allowed {allowed})")
        return ast.Subscript(
            value=ast.Name(id=base.id, ctx=ast.Load()),
            slice=ast.Constant(value=value),
            ctx=ast.Load(),
        )

    def visit_call(self, node: ast.Call) -> ast.expr:
        name = _qualified(node.func)
        short = name
        if name is not None:
            for prefix in _MODULE_PREFIXES:
                if name.startswith(prefix):
                    short = name[len(prefix) :]
                    break
        if short not in FUNCTIONS:
            shown = name if name is not None else ast.unparse(node.func)
            raise self.fail(node.func, f"unknown function {shown!r}", self.known_names())
        if node.keywords:
            raise self.fail(node, f"keyword arguments are not supported in {short}(...)")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                raise self.fail(arg, f"*-arguments are not supported in {short}(...)")
        path, lo, hi = FUNCTIONS[short]
        count = len(node.args)
        if count < lo or (hi is not None and count > hi):
            want = str(lo) if hi == lo else f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise self.fail(node, f"{short}(...) takes {want} argument(s), got {count}")
        args = [self.visit(a, in_call=True) for a in node.args]
        return ast.Call(func=_jnp(path), args=args, keywords=[])


def _literal_int(node: ast.expr) -> int | None:
    """The value of ``3`` or ``-3`` as written, else None."""
    sign = 1
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        sign, node = -1, node.operand
    if (
        isinstance(node, ast.Constant)
        and isinstance(node.value, int)
        and not isinstance(node.value, bool)
    ):
        return sign * node.value
    return None


def parse_expression(
    field_name: str,
    text: Any,
    n_states: int | None,
    params: dict[str, Param],
    allow_t: bool,
    allow_list: bool = False,
) -> ParsedExpression:
    """Parse and check one expression string; return it translated to ``jax.numpy``.

    ``n_states``: the state dimension for the index check (``None`` = unknown yet).
    ``allow_list``: the whole expression may be a list/tuple (a vector); its elements are
    returned in ``components``.
    """
    if not isinstance(text, str):
        raise CodegenError(field_name, f"expected an expression string, got {text!r}")
    source = text.strip()
    if not source:
        raise CodegenError(field_name, "empty expression", text)
    try:
        tree = ast.parse(source, mode="eval").body
    except SyntaxError as exc:
        col = exc.offset if exc.offset is not None else 1
        end = exc.end_offset if exc.end_offset and exc.end_lineno == exc.lineno else None
        raise CodegenError(
            field_name, f"syntax error: {exc.msg}", source, exc.lineno or 1, col, end
        ) from None
    checker = _Checker(field_name, source, n_states, params, allow_t)
    components: tuple[ast.expr, ...] | None = None
    if isinstance(tree, ast.List | ast.Tuple) and allow_list:
        if not tree.elts:
            raise CodegenError(field_name, "empty list", source)
        components = tuple(checker.visit(e) for e in tree.elts)
        translated: ast.expr = ast.List(elts=list(components), ctx=ast.Load())
        spans = tuple(_span(e) for e in tree.elts)
    else:
        if isinstance(tree, ast.List | ast.Tuple):
            raise checker.fail(tree, "expected a scalar expression, got a list")
        translated = checker.visit(tree)
        spans = (_span(tree),)
    return ParsedExpression(
        source,
        ast.unparse(tree),
        translated,
        components,
        spans,
        frozenset(checker.used),
        checker.uses_t,
    )


def _span(node: ast.expr) -> tuple[int, int, int | None]:
    lineno = node.lineno
    end = node.end_col_offset + 1 if node.end_lineno == lineno and node.end_col_offset else None
    return lineno, node.col_offset + 1, end
