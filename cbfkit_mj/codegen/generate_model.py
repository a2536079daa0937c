"""Generate a model package (plant, nominal controllers, certificates) from expression strings.

The paper's Listing 1, with ``cbfkit`` -> ``cbfkit_mj``::

    from cbfkit_mj.codegen.generate_model import generate_model

    x, y, v, th = "x[0]", "x[1]", "x[2]", "x[3]"
    generate_model(
        directory="./tutorials/models",
        model_name="accel_unicycle",
        drift_dynamics=[f"{v} * cos({th})", f"{v} * sin({th})", "0", "0"],
        control_matrix=["[0, 0]", "[0, 0]", "[1, 0]", "[0, 1]"],
        barrier_funcs=[f"({x} - xo)**2 + ({y} - yo)**2 - r**2", f"l**2 - {v}**2"],
        nominal_controller=f"kp * (norm([{x} - xg, {y} - yg]) - {v}), kp * (...)",
        params={"cbf": [{"xo: float": 1.0, "yo: float": 1.0, "r: float": 1.0},
                        {"l: float": 1.0}],
                "controller": {"kp: float": 1.0, "xg: float": 1.0, "yg: float": 1.0}},
    )

writes ``tutorials/models/accel_unicycle/``::

    __init__.py                         plant, controllers, certificate_functions
    plant.py                            plant(**dynamics_params) -> dynamics(x) -> (f, g)
    controllers/controller_1.py         controller_1(**params) -> controller(t, x) -> (u, data)
    certificate_functions/barrier_functions/barrier_k.py
                                        cbf(**params) -> h(t, x); cbfk_package
    certificate_functions/lyapunov_functions/lyapunov_k.py
                                        clf(**params) -> V(t, x); clfk_package

Every expression is parsed and checked (names, state indices, arity, shapes) before anything
is written; the package is written to a temporary folder next to the target and moved into
place, so a failure leaves nothing half-written. The files are deterministic and ruff-clean.
"""

from __future__ import annotations

import ast
import keyword
import os
import secrets
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from ._expressions import CodegenError, Param, ParsedExpression, parse_expression
from ._params import parse_param
from ._templates import MARKER, Certificate, ModelSpec, package_sources

__all__ = ["CodegenError", "generate_model", "build_sources"]

_PARAM_GROUPS = ("dynamics", "controller", "cbf", "clf")


def _as_list(field_name: str, value: Any) -> list[Any]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, Sequence):
        return list(value)
    raise CodegenError(field_name, f"expected a string or a list of strings, got {value!r}")


def _params(field_name: str, group: Any) -> tuple[Param, ...]:
    if group is None:
        return ()
    if not isinstance(group, Mapping):
        raise CodegenError(field_name, f"expected a dict like {{'kp: float': 1.0}}, got {group!r}")
    out = tuple(parse_param(field_name, key, value) for key, value in group.items())
    names = [p.name for p in out]
    for name in names:
        if names.count(name) > 1:
            raise CodegenError(field_name, f"parameter {name!r} is given twice")
    return out


def _group_list(
    params: Mapping[str, Any], key: str, count: int, shared_ok: bool
) -> list[tuple[Param, ...]]:
    """params[key] as one parameter tuple per expression (``count`` of them)."""
    group = params.get(key)
    if group is None:
        return [()] * count
    if isinstance(group, Mapping):
        if count == 1 or shared_ok:
            return [_params(f"params[{key!r}]", group)] * count
        raise CodegenError(
            f"params[{key!r}]",
            f"expected a list of {count} dicts (one per expression), got one dict",
        )
    if isinstance(group, Sequence) and not isinstance(group, str):
        if len(group) != count:
            raise CodegenError(
                f"params[{key!r}]",
                f"expected {count} dict(s), one per expression, got {len(group)}",
            )
        return [_params(f"params[{key!r}][{i}]", g) for i, g in enumerate(group)]
    raise CodegenError(f"params[{key!r}]", f"expected a dict or a list of dicts, got {group!r}")


def _shape_check(field_name: str, expr: ParsedExpression, n: int, params: Sequence[Param]) -> None:
    """Trace every component with abstract inputs; each must be a scalar.

    Catches what the name check cannot: shape mismatches (``dot([1, 2], x)`` with 4 states),
    non-scalar components (``norm`` of a vector placed in one slot of ``f``).
    """
    specs: dict[str, jax.ShapeDtypeStruct] = {}
    for p in params:
        if p.shape is None:
            if p.name in expr.params_used:
                return  # an Array parameter without a default has no known shape
            continue
        dtype = jnp.int32 if p.type == "int" else jnp.float32
        specs[p.name] = jax.ShapeDtypeStruct(p.shape, dtype)
    trees = expr.components if expr.components is not None else (expr.tree,)
    for index, tree in enumerate(trees):
        code = compile(ast.unparse(tree), f"<{field_name}>", "eval")

        def fn(t: Any, x: Any, kw: Any, code: Any = code) -> Any:
            return eval(code, {"jnp": jnp}, {"t": t, "x": x, **kw})

        try:
            out = jax.eval_shape(
                fn,
                jax.ShapeDtypeStruct((), jnp.float32),
                jax.ShapeDtypeStruct((n,), jnp.float32),
                specs,
            )
        except Exception as exc:  # any tracing failure is a bad expression
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            where = None if expr.components is None and index == 0 else index
            raise expr.error(
                field_name,
                f"cannot be evaluated with x of shape ({n},): {type(exc).__name__}: {first}",
                where,
            ) from None
        if getattr(out, "shape", None) != ():
            where = index if expr.components is not None else None
            what = "each entry" if expr.components is not None else "the expression"
            raise expr.error(field_name, f"{what} must be a scalar, got shape {out.shape}", where)


def build_spec(
    model_name: str,
    drift_dynamics: Any,
    control_matrix: Any,
    barrier_funcs: Any,
    nominal_controller: Any,
    params: Mapping[str, Any] | None,
    lyapunov_funcs: Any = None,
) -> ModelSpec:
    """Check every input of :func:`generate_model` and return the model spec (writes nothing)."""
    if (
        not isinstance(model_name, str)
        or not model_name.isidentifier()
        or keyword.iskeyword(model_name)
    ):
        raise CodegenError("model_name", f"must be a valid Python identifier, got {model_name!r}")
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise CodegenError("params", f"expected a dict, got {params!r}")
    for key in params:
        if key not in _PARAM_GROUPS:
            raise CodegenError("params", f"unknown group {key!r}; groups are {_PARAM_GROUPS}")

    dynamics_params = _params("params['dynamics']", params.get("dynamics"))
    dyn_map = {p.name: p for p in dynamics_params}

    # Drift: a list of n strings, or one string holding a list.
    if isinstance(drift_dynamics, str):
        drift = parse_expression(
            "drift_dynamics", drift_dynamics, None, dyn_map, False, allow_list=True
        )
        if drift.components is None:
            raise CodegenError(
                "drift_dynamics", "a single string must be a list '[f0, f1, ...]'", drift.text
            )
    else:
        items = _as_list("drift_dynamics", drift_dynamics)
        if not items:
            raise CodegenError("drift_dynamics", "needs at least one entry (one per state)")
        parsed = [
            parse_expression(f"drift_dynamics[{i}]", s, len(items), dyn_map, False)
            for i, s in enumerate(items)
        ]
        for i, p in enumerate(parsed):
            _shape_check(f"drift_dynamics[{i}]", p, len(items), dynamics_params)
        drift = _join(parsed)
    n = len(drift.components or ())
    # Re-check the indices now that n is known (the single-string form parsed with n unknown).
    if isinstance(drift_dynamics, str):
        drift = parse_expression(
            "drift_dynamics", drift_dynamics, n, dyn_map, False, allow_list=True
        )
        _shape_check("drift_dynamics", drift, n, dynamics_params)

    # Control matrix: n row strings "[g_i0, ..., g_im]", or one string "[[...], ...]".
    if isinstance(control_matrix, str):
        source = control_matrix.strip()
        try:
            tree = ast.parse(source, mode="eval").body
        except SyntaxError:
            parse_expression("control_matrix", control_matrix, n, dyn_map, False)  # raises
            raise  # pragma: no cover - parse_expression raised already
        if (
            not isinstance(tree, ast.List | ast.Tuple)
            or not tree.elts
            or not all(isinstance(e, ast.List | ast.Tuple) for e in tree.elts)
        ):
            raise CodegenError(
                "control_matrix",
                "a single string must be a nested list '[[g00, g01], [g10, g11], ...]'",
                source,
            )
        row_texts = [ast.get_source_segment(source, e) or ast.unparse(e) for e in tree.elts]
        row_fields = [f"control_matrix (row {i})" for i in range(len(row_texts))]
    else:
        row_texts = _as_list("control_matrix", control_matrix)
        row_fields = [f"control_matrix[{i}]" for i in range(len(row_texts))]
    if len(row_texts) != n:
        raise CodegenError(
            "control_matrix",
            f"has {len(row_texts)} rows, but drift_dynamics has {n} entries (one row per state)",
        )
    rows = []
    for fld, text in zip(row_fields, row_texts, strict=True):
        row = parse_expression(fld, text, n, dyn_map, False, allow_list=True)
        if row.components is None:
            row = parse_expression(fld, f"[{row.text}]", n, dyn_map, False, allow_list=True)
        rows.append((fld, row))
    m = len(rows[0][1].components or ())
    for fld, row in rows:
        if len(row.components or ()) != m:
            raise CodegenError(
                fld,
                f"has {len(row.components or ())} columns, but row 0 has "
                f"{m} (one column per input)",
                row.text,
            )
    control = tuple(row for _, row in rows)

    for fld, row in rows:
        _shape_check(fld, row, n, dynamics_params)

    # Nominal controllers: one string "u0, u1" / "[u0, u1]", or a list of such strings.
    controllers: list[tuple[ParsedExpression, tuple[Param, ...]]] = []
    if nominal_controller is not None:
        texts = _as_list("nominal_controller", nominal_controller)
        groups = _group_list(params, "controller", len(texts), shared_ok=True)
        for i, (text, group) in enumerate(zip(texts, groups, strict=True)):
            fld = (
                "nominal_controller"
                if isinstance(nominal_controller, str)
                else (f"nominal_controller[{i}]")
            )
            pmap = {p.name: p for p in group}
            expr = parse_expression(fld, text, n, pmap, True, allow_list=True)
            size = len(expr.components) if expr.components is not None else 1
            if size != m:
                raise CodegenError(
                    fld,
                    f"gives {size} input(s), but the control matrix has {m} column(s)",
                    expr.text,
                )
            _shape_check(fld, expr, n, group)
            controllers.append((expr, group))
    elif "controller" in params:
        raise CodegenError("params['controller']", "given, but nominal_controller is None")

    def certificates(funcs: Any, field_name: str, key: str) -> tuple[Certificate, ...]:
        if funcs is None:
            if key in params:
                raise CodegenError(f"params[{key!r}]", f"given, but {field_name} is None")
            return ()
        texts = _as_list(field_name, funcs)
        groups = _group_list(params, key, len(texts), shared_ok=False)
        out = []
        for i, (text, group) in enumerate(zip(texts, groups, strict=True)):
            fld = field_name if isinstance(funcs, str) else f"{field_name}[{i}]"
            expr = parse_expression(fld, text, n, {p.name: p for p in group}, True)
            _shape_check(fld, expr, n, group)
            out.append(Certificate(expr, group))
        return tuple(out)

    barriers = certificates(barrier_funcs, "barrier_funcs", "cbf")
    lyapunovs = certificates(lyapunov_funcs, "lyapunov_funcs", "clf")
    return ModelSpec(
        model_name, n, m, drift, control, dynamics_params, tuple(controllers), barriers, lyapunovs
    )


def _join(parsed: list[ParsedExpression]) -> ParsedExpression:
    """Several scalar expressions -> one list expression (components keep their own text)."""
    trees = tuple(p.tree for p in parsed)
    normalized = "[" + ", ".join(p.normalized for p in parsed) + "]"
    return ParsedExpression(
        text=normalized,
        normalized=normalized,
        tree=ast.List(elts=list(trees), ctx=ast.Load()),
        components=trees,
        spans=tuple((1, 1, None) for _ in parsed),
        params_used=frozenset().union(*(p.params_used for p in parsed)),
        uses_t=any(p.uses_t for p in parsed),
    )


def build_sources(
    model_name: str,
    drift_dynamics: Any,
    control_matrix: Any,
    barrier_funcs: Any,
    nominal_controller: Any,
    params: Mapping[str, Any] | None = None,
    lyapunov_funcs: Any = None,
) -> dict[str, str]:
    """The files :func:`generate_model` would write: relative path -> contents (no I/O)."""
    spec = build_spec(
        model_name,
        drift_dynamics,
        control_matrix,
        barrier_funcs,
        nominal_controller,
        params,
        lyapunov_funcs,
    )
    return package_sources(spec)


def _is_generated(folder: Path) -> bool:
    init = folder / "__init__.py"
    try:
        head = init.read_text(encoding="utf-8")[:400]
    except OSError:
        return False
    return MARKER in head


def generate_model(
    directory: str | os.PathLike[str],
    model_name: str,
    drift_dynamics: Any,
    control_matrix: Any,
    barrier_funcs: Any = None,
    nominal_controller: Any = None,
    params: Mapping[str, Any] | None = None,
    lyapunov_funcs: Any = None,
    *,
    overwrite: bool = True,
) -> Path:
    """Write the model package ``directory/model_name`` and return its path.

    Args:
        directory: parent folder (created if missing). Import the package with
            ``directory``'s parent on ``sys.path`` (``import models.accel_unicycle``) or with
            :func:`cbfkit_mj.codegen.load_model`.
        model_name: package name (a Python identifier).
        drift_dynamics: ``f(x)``: a list of ``n`` expression strings over ``x[0]..x[n-1]`` (or
            one string ``"[f0, f1, ...]"``); ``n`` is its length.
        control_matrix: ``g(x)``: ``n`` row strings ``"[g_i0, ..., g_i(m-1)]"`` (or one string
            holding the nested list); ``m`` is the row length.
        barrier_funcs: ``h_k(t, x)`` strings (or one string); may use ``t``.
        nominal_controller: one string with ``m`` comma-separated entries (``"u0, u1"`` or
            ``"[u0, u1]"``), or a list of such strings (controller_1, controller_2, ...);
            may use ``t``. ``None`` writes a ``zero_controller``.
        params: ``{"dynamics": {...}, "controller": {...} or [{...}, ...],
            "cbf": [{...}, ...], "clf": [{...}, ...]}`` with keys ``"name: type"`` (``float``,
            ``int`` or ``Array``) and default values (``None``: required argument).
        lyapunov_funcs: ``V_k(t, x)`` strings (or one string).
        overwrite: replace an existing package previously written by this function (a folder
            not written by it is never replaced: ``FileExistsError``).

    Expressions may use ``+ - * / // % ** @``, single comparisons, numbers, the names above and
    the functions in :data:`cbfkit_mj.codegen.FUNCTIONS` (NumPy names mapped to ``jax.numpy``:
    ``sin``, ``arctan2``, ``norm``, ``where``, ...; ``np.`` / ``jnp.`` prefixes are accepted).

    Raises:
        CodegenError: (a ``ValueError``) for a syntax error, an unknown name or function, a
            state index out of range, a wrong number of arguments, rows or inputs, a
            non-scalar entry; the message shows the expression and the position.
        FileExistsError: the target exists and was not generated, or ``overwrite`` is False.
    """
    files = build_sources(
        model_name,
        drift_dynamics,
        control_matrix,
        barrier_funcs,
        nominal_controller,
        params,
        lyapunov_funcs,
    )
    parent = Path(directory)
    target = parent / model_name
    if target.exists() or target.is_symlink():
        if not target.is_dir() or not _is_generated(target):
            raise FileExistsError(
                f"{target} exists and was not written by generate_model; refusing to replace it"
            )
        if not overwrite:
            raise FileExistsError(f"{target} exists (pass overwrite=True to replace it)")
    parent.mkdir(parents=True, exist_ok=True)
    staging = parent / f".{model_name}.tmp-{secrets.token_hex(6)}"
    staging.mkdir()
    try:
        for rel in sorted(files):
            path = staging / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(files[rel])
        if target.exists():
            backup = parent / f".{model_name}.old-{secrets.token_hex(6)}"
            os.replace(target, backup)
            try:
                os.replace(staging, target)
            except BaseException:
                os.replace(backup, target)
                raise
            shutil.rmtree(backup, ignore_errors=True)
        else:
            os.replace(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target
