"""Code generation (paper Listing 1): round trips against the hand-written models, errors for
bad expressions, nothing half-written, deterministic and ruff-clean output."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbfkit_mj.certificates import (
    certificate_package,
    circle_obstacle,
    goal_distance,
    half_plane,
    linear_class_k,
    moving_obstacle,
    speed_limit,
)
from cbfkit_mj.codegen import CodegenError, build_sources, generate_model, load_model
from cbfkit_mj.codegen._format import WIDTH, emit
from cbfkit_mj.systems import unicycle, van_der_pol

# the module (the package attribute of the same name is the function)
gm_module = importlib.import_module("cbfkit_mj.codegen.generate_model")


def _theta_d(x: str, y: str, th: str) -> str:
    thd = f"arctan2(yg - {y}, xg - {x})"
    return f"{th} + arctan2(sin({thd} - {th}), cos({thd} - {th}))"


def listing1() -> dict:
    """The arguments of the paper's Listing 1 (verbatim expressions)."""
    x, y, v, th = "x[0]", "x[1]", "x[2]", "x[3]"
    u_nom = f"kp * (norm([{x} - xg, {y} - yg]) - {v}), kp * ({_theta_d(x, y, th)} - {th})"
    return dict(
        model_name="accel_unicycle",
        drift_dynamics=[f"{v} * cos({th})", f"{v} * sin({th})", "0", "0"],
        control_matrix=["[0, 0]", "[0, 0]", "[1, 0]", "[0, 1]"],
        barrier_funcs=[f"({x} - xo)**2 + ({y} - yo)**2 - r**2", f"l**2 - {v}**2"],
        nominal_controller=u_nom,
        params={
            "cbf": [{"xo: float": 1.0, "yo: float": 1.0, "r: float": 1.0}, {"l: float": 1.0}],
            "controller": {"kp: float": 1.0, "xg: float": 1.0, "yg: float": 1.0},
        },
    )


def vdp_args() -> dict:
    return dict(
        model_name="vdp",
        drift_dynamics=["x[1]", "mu * (1 - x[0]**2) * x[1] - x[0]"],
        control_matrix=["[0]", "[1]"],
        barrier_funcs=["dot(c, [x[0], x[1]]) - b"],
        nominal_controller="-mu * (1 - x[0]**2) * x[1] + x[0] - k1 * x[0] - k2 * x[1]",
        params={
            "dynamics": {"mu: float": 1.0},
            "controller": {"mu: float": 1.0, "k1: float": 1.0, "k2: float": 2.0},
            "cbf": [{"c: Array": (1.0, -0.5), "b: float": -2.0}],
            "clf": [{"xg: float": 0.0, "yg: float": 0.0}],
        },
        lyapunov_funcs=["(x[0] - xg)**2 + (x[1] - yg)**2"],
    )


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("gen") / "models"
    generate_model(root, **listing1())
    generate_model(root, **vdp_args())
    generate_model(
        root,
        model_name="moving",
        drift_dynamics=listing1()["drift_dynamics"],
        control_matrix=listing1()["control_matrix"],
        barrier_funcs="(x[0] - (cx + vx * t))**2 + (x[1] - (cy + vy * t))**2 - r**2",
        nominal_controller="[0.5 * t - x[2], 0]",
        params={
            "cbf": {
                "cx: float": 1.0,
                "cy: float": 0.5,
                "vx: float": -0.3,
                "vy: float": 0.2,
                "r: float": 0.4,
            }
        },
    )
    return root


def _states(key: jax.Array, count: int, lo: list[float], hi: list[float]) -> jax.Array:
    lo_a, hi_a = jnp.asarray(lo), jnp.asarray(hi)
    return lo_a + (hi_a - lo_a) * jax.random.uniform(key, (count, len(lo)))


# ----------------------------------------------------------------------------- round trips


def _on_states(fn, t, xs):
    """``fn(t, x)`` at every row of ``xs`` (one compiled, vmapped call)."""
    return jax.jit(jax.vmap(fn, in_axes=(None, 0)))(t, xs)


def test_unicycle_round_trip_matches_hand_written(models_dir: Path) -> None:
    model = load_model(models_dir, "accel_unicycle")
    from accel_unicycle.certificate_functions.barrier_functions.barrier_1 import cbf
    from accel_unicycle.certificate_functions.barrier_functions.barrier_2 import cbf2_package

    with jax.enable_x64(True):
        xs = _states(jax.random.key(0), 256, [-3, -3, -1, -np.pi], [3, 3, 1, np.pi])
        f, g = jax.jit(jax.vmap(model.plant()))(xs)
        fr, gr = jax.jit(jax.vmap(unicycle.dynamic_unicycle()))(xs)
        assert f.shape == (256, 4) and g.shape == (256, 4, 2) and f.dtype == jnp.float64
        np.testing.assert_allclose(f, fr, atol=1e-12)
        np.testing.assert_array_equal(g, gr)

        gen_ctrl = model.controllers.controller_1(kp=1.3, xg=-2.0, yg=-1.5)
        ref_ctrl = unicycle.dynamic_goal_controller(kp=1.3, xg=-2.0, yg=-1.5)
        (u, data), (ur, _) = _on_states(gen_ctrl, 0.0, xs), _on_states(ref_ctrl, 0.0, xs)
        np.testing.assert_allclose(u, ur, atol=1e-12)
        np.testing.assert_array_equal(data["u_nom"], u)

        np.testing.assert_allclose(
            _on_states(cbf(xo=0.9, yo=1.0, r=0.5), 0.0, xs),
            _on_states(circle_obstacle([0.9, 1.0], 0.5), 0.0, xs),
            atol=1e-12,
        )
        pkg = cbf2_package(certificate_conditions=linear_class_k(1.0), l=0.7)
        ref_pkg = certificate_package(lambda: speed_limit(0.7, index=2), 4)(
            certificate_conditions=linear_class_k(1.0)
        )
        np.testing.assert_allclose(
            _on_states(pkg.functions[0], 0.0, xs), 0.49 - xs[:, 2] ** 2, atol=1e-12
        )
        np.testing.assert_allclose(
            _on_states(pkg.jacobians[0], 0.0, xs),
            _on_states(ref_pkg.jacobians[0], 0.0, xs),
            atol=1e-12,
        )
    assert model.STATE_DIM == 4 and model.CONTROL_DIM == 2


def test_unicycle_round_trip_float32_and_jit(models_dir: Path) -> None:
    model = load_model(models_dir, "accel_unicycle")
    xs = _states(jax.random.key(1), 256, [-3, -3, -1, -3], [3, 3, 1, 3])
    f, g = jax.jit(jax.vmap(model.plant()))(xs)
    fr, gr = jax.jit(jax.vmap(unicycle.dynamic_unicycle()))(xs)
    assert f.dtype == jnp.float32 and f.shape == (256, 4) and g.shape == (256, 4, 2)
    np.testing.assert_allclose(f, fr, atol=1e-6)
    np.testing.assert_array_equal(g, gr)
    h = model.certificate_functions.barrier_functions.barrier_1.cbf(xo=0.0, yo=0.0, r=1.0)
    out = jax.jit(h)(0.0, xs[0])
    assert out.shape == () and out.dtype == jnp.float32


def test_van_der_pol_round_trip(models_dir: Path) -> None:
    model = load_model(models_dir, "vdp")
    bars = model.certificate_functions.barrier_functions
    lyap = model.certificate_functions.lyapunov_functions
    with jax.enable_x64(True):
        xs = _states(jax.random.key(2), 128, [-3, -3], [3, 3])
        for mu in (0.0, 0.7, 2.5):
            f, g = jax.jit(jax.vmap(model.plant(mu=mu)))(xs)
            fr, gr = jax.jit(jax.vmap(van_der_pol.van_der_pol(mu)))(xs)
            assert g.shape == (128, 2, 1)
            np.testing.assert_allclose(f, fr, atol=1e-12)
            np.testing.assert_array_equal(g, gr)
            ctrl = model.controllers.controller_1(mu=mu, k1=1.5, k2=0.8)
            ctrl_ref = van_der_pol.stabilizing_controller(mu=mu, k1=1.5, k2=0.8)
            np.testing.assert_allclose(
                _on_states(ctrl, 0.0, xs)[0], _on_states(ctrl_ref, 0.0, xs)[0], atol=1e-12
            )
        # Array parameter: h = c . (x0, x1) - b equals the library half-plane.
        np.testing.assert_allclose(
            _on_states(bars.barrier_1.cbf(c=(0.3, 2.0), b=0.25), 0.0, xs),
            _on_states(half_plane([0.3, 2.0], 0.25), 0.0, xs),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            _on_states(lyap.lyapunov_1.clf(xg=0.5, yg=-1.0), 0.0, xs),
            _on_states(goal_distance([0.5, -1.0]), 0.0, xs),
            atol=1e-12,
        )
        pkg = lyap.clf1_package(certificate_conditions=linear_class_k(2.0), xg=0.5, yg=-1.0)
        np.testing.assert_allclose(
            _on_states(pkg.jacobians[0], 0.0, xs), 2 * (xs - jnp.array([0.5, -1.0])), atol=1e-12
        )


def test_time_varying_barrier_round_trip(models_dir: Path) -> None:
    model = load_model(models_dir, "moving")
    pkg = model.certificate_functions.barrier_functions.cbf1_package
    with jax.enable_x64(True):
        ours = pkg(
            certificate_conditions=linear_class_k(1.0), cx=1.0, cy=0.5, vx=-0.3, vy=0.2, r=0.4
        )
        ref = certificate_package(lambda: moving_obstacle([1.0, 0.5], [-0.3, 0.2], 0.4), 4)(
            certificate_conditions=linear_class_k(1.0)
        )
        xs = _states(jax.random.key(3), 64, [-3, -3, -1, -3], [3, 3, 1, 3])
        ts = jax.random.uniform(jax.random.key(4), (64,), maxval=10.0)
        for field in ("functions", "partials", "jacobians"):
            ours_k, ref_k = getattr(ours, field)[0], getattr(ref, field)[0]
            np.testing.assert_allclose(
                jax.jit(jax.vmap(ours_k))(ts, xs), jax.jit(jax.vmap(ref_k))(ts, xs), atol=1e-12
            )
        u, _ = jax.jit(jax.vmap(model.controllers.controller_1()))(ts, xs)
        np.testing.assert_allclose(u, np.stack([0.5 * ts - xs[:, 2], 0 * ts], 1), atol=1e-12)


# ----------------------------------------------------------------------------- errors


def _gen(tmp_path: Path, **changes) -> Path:
    args = listing1()
    if "params" in changes:  # keep the controller's parameters unless replaced
        changes["params"] = {"controller": args["params"]["controller"], **changes["params"]}
    args.update(changes)
    return generate_model(tmp_path / "models", **args)


def _assert_nothing_written(tmp_path: Path) -> None:
    assert not (tmp_path / "models").exists()


@pytest.mark.parametrize(
    ("changes", "field", "reason", "col", "end_col"),
    [
        # syntax error: position of the offending token
        (
            {"barrier_funcs": ["(x[0] - xo)**2 +* 2", "l"]},
            "barrier_funcs[0]",
            "syntax error",
            17,
            None,
        ),
        # unknown name, with its span
        (
            {"barrier_funcs": ["(x[0] - xoo)**2 - r**2", "l"]},
            "barrier_funcs[0]",
            "unknown name 'xoo'",
            9,
            12,
        ),
        # state index out of range (n = 4)
        (
            {"drift_dynamics": ["x[2] * cos(x[3])", "x[2] * sin(x[4])", "0", "0"]},
            "drift_dynamics[1]",
            "state index 4 is out of range (allowed 0..3)",
            12,
            16,
        ),
        ({"drift_dynamics": ["x[-1]", "0", "0", "0"]}, "drift_dynamics[0]", "out of range", 1, 6),
        (
            {"drift_dynamics": ["x[0.5]", "0", "0", "0"]},
            "drift_dynamics[0]",
            "must be a literal integer",
            3,
            6,
        ),
        (
            {"control_matrix": ["[0, 0]", "[0, 0]", "[1, x[9]]", "[0, 1]"]},
            "control_matrix[2]",
            "state index 9",
            5,
            9,
        ),
        # unknown function, wrong arity, t in the dynamics, forbidden constructs
        (
            {"drift_dynamics": ["x[2] * cosine(x[3])", "0", "0", "0"]},
            "drift_dynamics[0]",
            "unknown function 'cosine'",
            8,
            14,
        ),
        (
            {"drift_dynamics": ["arctan2(x[1])", "0", "0", "0"]},
            "drift_dynamics[0]",
            "takes 2 argument(s), got 1",
            1,
            14,
        ),
        (
            {"drift_dynamics": ["t * x[2]", "0", "0", "0"]},
            "drift_dynamics[0]",
            "the time t is not available",
            1,
            2,
        ),
        (
            {"barrier_funcs": ["x[0] if x[1] > 0 else x[2]", "l"]},
            "barrier_funcs[0]",
            "cannot be traced",
            1,
            None,
        ),
        (
            {"barrier_funcs": ["x[0] > 0 and x[1] > 0", "l"]},
            "barrier_funcs[0]",
            "cannot be traced",
            1,
            None,
        ),
        (
            {"barrier_funcs": ["__import__('os')", "l"]},
            "barrier_funcs[0]",
            "unknown function '__import__'",
            1,
            11,
        ),
        ({"barrier_funcs": ["x.sum()", "l"]}, "barrier_funcs[0]", "unknown function", 1, 6),
        ({"barrier_funcs": ["'a'", "l"]}, "barrier_funcs[0]", "only numbers", 1, 4),
        ({"barrier_funcs": ["norm(x, 2)", "l"]}, "barrier_funcs[0]", "takes 1 argument(s)", 1, 11),
        # shape check: a vector where a scalar is needed
        (
            {"barrier_funcs": ["x[0] * 2", "x * l"]},
            "barrier_funcs[1]",
            "must be a scalar",
            None,
            None,
        ),
        (
            {"drift_dynamics": ["dot([1, 2], x)", "0", "0", "0"]},
            "drift_dynamics[0]",
            "cannot be evaluated",
            None,
            None,
        ),
    ],
)
def test_bad_expressions_raise_with_position(
    tmp_path: Path, changes: dict, field: str, reason: str, col: int | None, end_col: int | None
) -> None:
    with pytest.raises(CodegenError) as info:
        _gen(tmp_path, **changes)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.field == field
    assert reason in err.reason
    if col is not None:
        assert err.col == col
    if end_col is not None:
        assert err.end_col == end_col
    text = str(err)
    assert field in text and err.expression is not None and err.expression in text
    if col is not None:  # a caret line under the expression
        caret = text.splitlines()[2]
        assert caret.index("^") == 4 + col - 1
    _assert_nothing_written(tmp_path)


def test_unknown_name_lists_what_is_allowed(tmp_path: Path) -> None:
    with pytest.raises(CodegenError, match=r"names allowed here: x\[0\]..x\[3\], t, xo, yo, r"):
        _gen(tmp_path, barrier_funcs=["(x[0] - xoo)**2 - r**2", "l"])


def test_syntax_error_reports_the_position(tmp_path: Path) -> None:
    with pytest.raises(CodegenError) as info:
        _gen(tmp_path, nominal_controller="kp * (x[0] - xg, kp")
    assert info.value.field == "nominal_controller"
    assert "syntax error" in info.value.reason and info.value.col is not None


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"control_matrix": ["[0, 0]", "[1, 0]", "[0, 1]"]}, "has 3 rows"),
        ({"control_matrix": ["[0, 0]", "[0, 0]", "[1]", "[0, 1]"]}, "has 1 columns"),
        ({"nominal_controller": "kp * x[0]"}, "gives 1 input"),
        ({"params": {"cbf": [{"xo: float": 1.0}]}}, "expected 2 dict"),
        (
            {"params": {"cbf": [{"xo: complex": 1.0, "yo": 1, "r": 1}, {"l": 1}]}},
            "has type 'complex'",
        ),
        ({"params": {"cbf": [{"x: float": 1.0}, {"l: float": 1}]}}, "reserved"),
        ({"params": {"cbf": [{"sin: float": 1.0}, {"l: float": 1}]}}, "reserved"),
        ({"params": {"cbf": [{"2r: float": 1.0}, {"l: float": 1}]}}, "not a valid identifier"),
        ({"params": {"cbf": [{"r: float": "big"}, {"l: float": 1}]}}, "is a float"),
        ({"params": {"cbf": [{"r: int": 1.5}, {"l: float": 1}]}}, "is an int"),
        ({"params": {"gains": {}}}, "unknown group 'gains'"),
        ({"model_name": "accel-unicycle"}, "valid Python identifier"),
        ({"model_name": "class"}, "valid Python identifier"),
        ({"drift_dynamics": []}, "at least one entry"),
        ({"drift_dynamics": "x[2] * cos(x[3])"}, "must be a list"),
    ],
)
def test_bad_model_descriptions(tmp_path: Path, changes: dict, match: str) -> None:
    with pytest.raises(CodegenError, match=match):
        _gen(tmp_path, **changes)
    _assert_nothing_written(tmp_path)


def test_single_string_forms_and_np_prefixes(tmp_path: Path) -> None:
    root = generate_model(
        tmp_path / "models",
        "di",
        drift_dynamics="[x[1], 0]",
        control_matrix="[[0], [1]]",
        barrier_funcs="np.cos(x[0]) + jnp.pi - x[1]",
        nominal_controller="-x[0] - x[1]",
    )
    model = load_model(root.parent, "di")
    f, g = model.plant()(jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(f, [2.0, 0.0])
    np.testing.assert_allclose(g, [[0.0], [1.0]])
    h = model.certificate_functions.barrier_functions.barrier_1.cbf()
    np.testing.assert_allclose(h(0.0, jnp.array([1.0, 2.0])), np.cos(1.0) + np.pi - 2.0, rtol=1e-6)
    u, _ = model.controllers.controller_1()(0.0, jnp.array([1.0, 2.0]))
    assert u.shape == (1,) and float(u[0]) == -3.0
    with pytest.raises(CodegenError, match=r"state index 2 is out of range") as info:
        generate_model(
            tmp_path / "other",
            "di",
            drift_dynamics="[x[1], x[2]]",
            control_matrix="[[0], [1]]",
            barrier_funcs=None,
            nominal_controller=None,
        )
    assert info.value.col == 8
    with pytest.raises(CodegenError, match=r"control_matrix \(row 1\): state index 5") as info:
        generate_model(
            tmp_path / "other",
            "di",
            drift_dynamics="[x[1], 0]",
            control_matrix="[[0], [x[5]]]",
            barrier_funcs=None,
            nominal_controller=None,
        )
    assert not (tmp_path / "other").exists()


# ----------------------------------------------------------------------------- file system


def test_nothing_half_written_when_the_move_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = _gen(tmp_path)
    before = {p: p.read_bytes() for p in target.rglob("*.py")}

    def boom(src, dst):  # the final rename into place fails
        raise OSError("disk full")

    monkeypatch.setattr(gm_module.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        _gen(tmp_path, barrier_funcs=["x[0]", "x[1]"])
    monkeypatch.undo()
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["accel_unicycle"]
    assert {p: p.read_bytes() for p in target.rglob("*.py")} == before


def test_refuses_to_replace_a_folder_it_did_not_write(tmp_path: Path) -> None:
    own = tmp_path / "models" / "accel_unicycle"
    own.mkdir(parents=True)
    (own / "__init__.py").write_text("# my own code\n")
    with pytest.raises(FileExistsError, match="not written by generate_model"):
        _gen(tmp_path)
    assert (own / "__init__.py").read_text() == "# my own code\n"
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["accel_unicycle"]


def test_regenerating_replaces_and_reloads(tmp_path: Path) -> None:
    _gen(tmp_path)
    first = load_model(tmp_path / "models", "accel_unicycle")
    assert len(first.certificate_functions.barrier_functions.__all__) == 4
    with pytest.raises(FileExistsError, match="overwrite"):
        generate_model(tmp_path / "models", overwrite=False, **listing1())
    args = listing1()
    args["barrier_funcs"] = ["x[0] - xo"]
    args["params"] = {**args["params"], "cbf": [{"xo: float": 0.0}]}
    generate_model(tmp_path / "models", **args)
    second = load_model(tmp_path / "models", "accel_unicycle")
    assert second.certificate_functions.barrier_functions.__all__ == ["barrier_1", "cbf1_package"]
    assert sorted(p.name for p in (tmp_path / "models").iterdir()) == ["accel_unicycle"]


def test_output_is_deterministic(tmp_path: Path) -> None:
    a = _gen(tmp_path / "a")
    b = _gen(tmp_path / "b")
    files_a = {p.relative_to(a): p.read_bytes() for p in sorted(a.rglob("*")) if p.is_file()}
    files_b = {p.relative_to(b): p.read_bytes() for p in sorted(b.rglob("*")) if p.is_file()}
    assert files_a == files_b and len(files_a) == 8
    # Another interpreter with another hash seed gives the same bytes.
    here = str(Path(__file__).parent)
    code = (
        f"import json, sys; sys.path.insert(0, {here!r}); from test_codegen import "
        "listing1, vdp_args; from cbfkit_mj.codegen import build_sources; "
        "print(json.dumps([build_sources(**listing1()), build_sources(**vdp_args())]))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    other = json.loads(out.stdout)
    assert other == [build_sources(**listing1()), build_sources(**vdp_args())]


def _long_model() -> dict:
    """Long expressions, many and ambiguous parameter names: stresses the line wrapping."""
    terms = " + ".join(f"gain_{i} * sin(x[{i % 3}] - offset_{i}) ** 2" for i in range(8))
    ctrl = {f"gain_{i}: float": 0.1 * i for i in range(8)}
    ctrl.update({f"offset_{i}: float": -0.5 * i for i in range(8)})
    ctrl["l: float"] = 1.0
    return dict(
        model_name="long_model",
        drift_dynamics=[
            f"({terms}) * l",
            "arctan2(x[1], x[0]) * " + terms.replace("sin", "cos"),
            "where(x[0] > 0, -x[2], x[2] ** 3)",
        ],
        control_matrix=["[1, 0]", "[0, cos(x[2])]", "[sin(x[2]), 1]"],
        barrier_funcs=[f"-({terms}) - (x[0] - x[1]) * (x[1] - x[2]) / (1 + x[2]**2)"],
        nominal_controller=f"{terms}, -({terms}) ** 2 - l",
        params={"dynamics": ctrl, "controller": ctrl, "cbf": [ctrl]},
        lyapunov_funcs=["x[0]**2 + x[1]**2 + x[2]**2"],
    )


def test_generated_files_pass_ruff(tmp_path: Path) -> None:
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    if not Path(ruff).exists():
        pytest.skip("ruff not installed")
    root = tmp_path / "models"
    generate_model(root, **listing1())
    generate_model(root, **vdp_args())
    generate_model(root, **_long_model())
    # The generated package is user code: cbfkit_mj is third-party to it. The rules are the
    # project's (pyproject.toml), without its E741 exemption.
    proc = subprocess.run(
        [
            ruff,
            "check",
            "--isolated",
            "--no-cache",
            "--select",
            "E,F,W,I,B,UP",
            "--line-length",
            "100",
            "--target-version",
            "py311",
            ".",
        ],
        cwd=root,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    longest = max(len(line) for p in root.rglob("*.py") for line in p.read_text().splitlines())
    assert longest <= 100
    # and the long model computes what its expressions say
    model = load_model(root, "long_model")
    x = jnp.array([0.3, -0.2, 0.5])
    f, g = model.plant()(x)
    gains, offs = 0.1 * np.arange(8), -0.5 * np.arange(8)
    xs = np.asarray(x)[np.arange(8) % 3]
    terms = np.sum(gains * np.sin(xs - offs) ** 2)
    np.testing.assert_allclose(f[0], terms, rtol=1e-5)
    np.testing.assert_allclose(f[2], -0.5, rtol=1e-6)  # where(x0 > 0, -x2, x2**3)
    np.testing.assert_allclose(g, [[1, 0], [0, np.cos(0.5)], [np.sin(0.5), 1]], rtol=1e-6)
    u, _ = model.controllers.controller_1()(0.0, x)
    np.testing.assert_allclose(u, [terms, -(terms**2) - 1.0], rtol=1e-5)


# ----------------------------------------------------------------------------- printer


_NAMES = st.sampled_from(["a", "bb", "x[3]", "a_rather_long_parameter_name", "k_0", "2", "0.5"])


def _trees() -> st.SearchStrategy[ast.expr]:
    leaves = _NAMES.map(lambda s: ast.parse(s, mode="eval").body)
    ops = st.sampled_from([ast.Add(), ast.Sub(), ast.Mult(), ast.Div(), ast.Pow(), ast.Mod()])

    def extend(children: st.SearchStrategy[ast.expr]) -> st.SearchStrategy[ast.expr]:
        binop = st.builds(lambda l, o, r: ast.BinOp(left=l, op=o, right=r), children, ops, children)
        unary = st.builds(lambda e: ast.UnaryOp(op=ast.USub(), operand=e), children)
        call = st.builds(
            lambda args: ast.Call(
                func=ast.parse("jnp.arctan2", mode="eval").body, args=args, keywords=[]
            ),
            st.lists(children, min_size=1, max_size=3),
        )
        compare = st.builds(
            lambda l, r: ast.Compare(left=l, ops=[ast.Lt()], comparators=[r]), children, children
        )
        return st.one_of(binop, unary, call, compare)

    return st.recursive(leaves, extend, max_leaves=40)


@settings(max_examples=300, deadline=None)
@given(_trees(), st.sampled_from([0, 8, 12]))
def test_printer_round_trips_and_respects_the_width(tree: ast.expr, indent: int) -> None:
    flat = ast.unparse(tree)
    prefix = " " * indent + "value = "
    text = prefix + emit(tree, len(prefix), indent)
    parsed = ast.parse(text.strip())
    assert isinstance(parsed.body[0], ast.Assign)
    assert ast.dump(parsed.body[0].value) == ast.dump(ast.parse(flat, mode="eval").body)
    if indent + 4 * _depth(tree) + 40 <= WIDTH:  # else the nesting alone overflows the width
        assert max(len(line) for line in text.splitlines()) <= WIDTH


def _depth(node: ast.AST) -> int:
    return 1 + max((_depth(c) for c in ast.iter_child_nodes(node)), default=0)


# ----------------------------------------------------------------------------- paper example


def test_paper_example_end_to_end(tmp_path: Path) -> None:
    """examples/unicycle_reach_avoid.py (Listings 1-4): safe, QP solved, reaches the goal."""
    spec = importlib.util.spec_from_file_location(
        "unicycle_reach_avoid", Path(__file__).parents[1] / "examples" / "unicycle_reach_avoid.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "out"
    code = module.main(["--out", str(out), "--models-dir", str(tmp_path / "gen")])
    summary = json.loads((out / "summary.json").read_text())
    assert code == 0, summary
    assert summary["safe"] and summary["all_qp_solved"] and summary["steps"] == 1000
    assert summary["min_obstacle_clearance_m"] > 0.1
    assert summary["max_speed_m_s"] <= 1.0 + 1e-3
    assert summary["final_goal_distance_m"] < 0.5
    for name in ("path", "states", "inputs", "barriers"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    assert (tmp_path / "gen" / "models" / "accel_unicycle" / "plant.py").is_file()
    assert "models" not in sys.modules or str(tmp_path / "gen") not in sys.path


def test_typed_and_required_parameters(tmp_path: Path) -> None:
    root = generate_model(
        tmp_path / "models",
        "typed",
        drift_dynamics=["x[1]", "-k * x[0]"],
        control_matrix=["[0]", "[1]"],
        barrier_funcs="norm(x - c) - rho",
        nominal_controller="-gains[0] * x[0] - gains[1] * x[1]",
        params={
            "dynamics": {"k: int": 2},
            "controller": {"gains: Array": [1.0, 2.0]},
            "cbf": {"c: Array": None, "rho: float": None},
        },
    )
    model = load_model(root.parent, "typed")
    x = jnp.array([0.5, -1.0])
    f, _ = model.plant()(x)
    np.testing.assert_allclose(f, [-1.0, -1.0])
    np.testing.assert_allclose(model.plant(k=3)(x)[0], [-1.0, -1.5])
    u, _ = model.controllers.controller_1()(0.0, x)
    np.testing.assert_allclose(u, [-0.5 + 2.0])
    cbf = model.certificate_functions.barrier_functions.barrier_1.cbf
    with pytest.raises(TypeError, match="rho"):
        cbf(c=(0.0, 0.0))  # required parameters have no default
    np.testing.assert_allclose(cbf(c=(0.5, 0.0), rho=0.25)(0.0, x), 1.0 - 0.25, rtol=1e-6)
    with pytest.raises(TypeError):
        cbf(0.0, 0.0)  # keyword-only, as in the paper's calls
    with pytest.raises(CodegenError, match="index of parameter gains 2 is out of range"):
        generate_model(
            tmp_path / "models",
            "typed2",
            drift_dynamics=["x[1]", "0"],
            control_matrix=["[0]", "[1]"],
            barrier_funcs=None,
            nominal_controller="gains[2]",
            params={"controller": {"gains: Array": [1.0, 2.0]}},
        )
