"""STL robustness in JAX against rtamt's discrete-time monitor and closed forms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj import stl

rtamt = pytest.importorskip("rtamt")


def _rtamt_robustness(phi, signals, names):
    spec = rtamt.StlDiscreteTimeSpecification()
    for n in names:
        spec.declare_var(n, "float")
    spec.spec = stl.to_rtamt(phi)
    spec.parse()
    T = len(next(iter(signals.values())))
    data = {"time": list(range(T))}
    data.update({n: [float(v) for v in signals[n]] for n in names})
    return np.array([r for _, r in spec.evaluate(data)])


def _random_formula(rng, depth, names):
    if depth == 0 or rng.random() < 0.25:
        return stl.Predicate(
            str(rng.choice(names)), str(rng.choice([">=", "<="])), float(rng.normal())
        )
    kind = rng.integers(6)
    a = int(rng.integers(0, 4))
    b = a + int(rng.integers(0, 6))
    iv = (float(a), math.inf) if rng.random() < 0.3 else (float(a), float(b))
    if kind == 0:
        return stl.Not(_random_formula(rng, depth - 1, names))
    if kind == 1:
        return stl.And(
            (_random_formula(rng, depth - 1, names), _random_formula(rng, depth - 1, names))
        )
    if kind == 2:
        return stl.Or(
            (_random_formula(rng, depth - 1, names), _random_formula(rng, depth - 1, names))
        )
    if kind == 3:
        return stl.Always(_random_formula(rng, depth - 1, names), iv)
    if kind == 4:
        return stl.Eventually(_random_formula(rng, depth - 1, names), iv)
    return stl.Until(
        _random_formula(rng, depth - 1, names), _random_formula(rng, depth - 1, names), iv
    )


# Two trace lengths only: eager JAX compiles each primitive once per shape, so few lengths keep
# this fast; windows reach past the end of both.
LENGTHS = (7, 23)


@pytest.mark.parametrize("x64", [True, False], ids=["float64", "float32"])
def test_matches_rtamt_on_random_formulas_and_traces(x64):
    rng = np.random.default_rng(0 if x64 else 1)
    names = ["p", "q"]
    checked = 0
    n_formulas = 50 if x64 else 25
    with jax.enable_x64(x64):
        for _ in range(n_formulas):
            phi = _random_formula(rng, 3, names)
            T = int(rng.choice(LENGTHS))
            signals = {n: rng.normal(size=T) for n in names}
            ref = _rtamt_robustness(phi, signals, names)
            ours = np.asarray(stl.robustness(phi, {k: jnp.asarray(v) for k, v in signals.items()}))
            assert ours.dtype == (np.float64 if x64 else np.float32)
            finite = np.isfinite(ref)
            # rtamt and we agree on where the window is empty (inf), and elsewhere to 1e-6.
            np.testing.assert_array_equal(np.isfinite(ours), finite)
            np.testing.assert_allclose(ours[finite], ref[finite], atol=1e-6, rtol=0)
            checked += int(finite.sum())
    assert checked > 250 * n_formulas // 30


def _brute(op, x, a, b):
    """``op`` over ``x[t+a .. t+b]`` cut at the end of the trace (NumPy reference)."""
    T = len(x)
    fill = np.inf if op is np.min else -np.inf
    return np.array([op(x[t + a : min(T, t + b + 1)]) if t + a < T else fill for t in range(T)])


def _brute_until(p, q, a, b):
    T = len(p)
    out = np.full(T, -np.inf)
    for t in range(T):
        for k in range(t + a, min(T, t + b + 1)):
            out[t] = max(out[t], min(q[k], np.min(p[t:k], initial=np.inf)))
    return out


def test_wide_windows_match_brute_force_and_rtamt():
    """Windows wider than the reduce_window / unrolled cut-off (the O(T) block algorithm and the
    looped Until), against the definitions and rtamt."""
    rng = np.random.default_rng(5)
    T = 160
    p, q = rng.normal(size=T), rng.normal(size=T)
    P, Q = stl.Predicate("p", ">=", 0.0), stl.Predicate("q", ">=", 0.0)
    rho = jax.jit(stl.robustness, static_argnums=0)  # one compilation per formula
    with jax.enable_x64(True):
        sig = {"p": jnp.asarray(p), "q": jnp.asarray(q)}
        for a, b in ((0, 40), (3, 99), (17, 33), (5, 300)):
            iv = (float(a), float(b))
            np.testing.assert_array_equal(rho(stl.Always(P, iv), sig), _brute(np.min, p, a, b))
            np.testing.assert_array_equal(rho(stl.Eventually(Q, iv), sig), _brute(np.max, q, a, b))
            np.testing.assert_array_equal(rho(stl.Until(P, Q, iv), sig), _brute_until(p, q, a, b))
        phi = stl.And((stl.Always(P, (2.0, 70.0)), stl.Until(P, Q, (1.0, 45.0))))
        ref = _rtamt_robustness(phi, {"p": p, "q": q}, ["p", "q"])
        ours = np.asarray(rho(phi, sig))
        finite = np.isfinite(ref)
        np.testing.assert_array_equal(np.isfinite(ours), finite)
        np.testing.assert_allclose(ours[finite], ref[finite], atol=1e-12)


def test_closed_forms():
    d = jnp.linspace(1.0, 0.0, 11)
    rho = stl.robustness(stl.Always(stl.Predicate("d", ">=", 0.25)), {"d": d}, dt=0.1)
    np.testing.assert_allclose(rho, d[-1] - 0.25 + 0 * d, atol=1e-7)  # suffix min = last value
    rho = stl.robustness(
        stl.Eventually(stl.Predicate("d", "<=", 0.5), (0.0, 0.2)), {"d": d}, dt=0.1
    )
    # max over a 3-sample window of 0.5 - d, cut at the end of the trace.
    expect = [0.5 - float(d[min(t + 2, 10)]) for t in range(11)]
    np.testing.assert_allclose(rho, expect, atol=1e-6)


def test_batched_and_differentiable():
    phi = stl.And(
        (
            stl.Always(stl.Predicate("distance", ">=", 0.5)),
            stl.Always(stl.Predicate("corridor_margin", ">=", 0.0)),
            stl.Eventually(stl.Predicate("goal_distance", "<=", 0.1), (0.0, 2.0)),
        )
    )
    key = jax.random.PRNGKey(0)
    B, T = 8, 50
    sig = {
        "distance": 1.0 + jax.random.normal(key, (B, T)),
        "corridor_margin": jnp.ones((B, T)),
        "goal_distance": jnp.linspace(1.0, 0.0, T) * jnp.ones((B, 1)),
    }
    one = jax.jit(lambda s: stl.robustness(phi, s, 0.1)[0])
    batched = jax.jit(jax.vmap(one))(sig)
    loop = [one({k: v[i] for k, v in sig.items()}) for i in range(B)]
    np.testing.assert_allclose(batched, loop, atol=1e-6)
    d = np.asarray(sig["distance"])

    @jax.jit
    def total(dist):
        return jax.vmap(one)({**sig, "distance": dist}).sum()

    grad = np.asarray(jax.grad(total)(sig["distance"]))
    assert np.isfinite(grad).all()
    # d rho / d distance: 1 at the arg-min sample of every trace whose safety part is the
    # binding one, 0 elsewhere
    safety = d.min(axis=1) - 0.5
    binding = safety <= np.asarray(batched) + 1e-6
    for i in range(B):
        expect = np.zeros(T)
        if binding[i]:
            expect[np.argmin(d[i])] = 1.0
        np.testing.assert_allclose(grad[i], expect, atol=1e-6)


def test_bad_input_named():
    with pytest.raises(ValueError, match="op"):
        stl.Predicate("d", ">", 0.0)
    with pytest.raises(ValueError, match="'z'"):
        stl.robustness(stl.Predicate("z", ">=", 0.0), {"d": jnp.zeros(3)})
    with pytest.raises(ValueError, match="interval"):
        stl.robustness(stl.Always(stl.Predicate("d", ">=", 0.0), (2.0, 1.0)), {"d": jnp.zeros(3)})
