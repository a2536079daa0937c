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
        return stl.Predicate(str(rng.choice(names)), str(rng.choice([">=", "<="])),
                             float(rng.normal()))
    kind = rng.integers(6)
    a = int(rng.integers(0, 4))
    b = a + int(rng.integers(0, 6))
    iv = (float(a), math.inf) if rng.random() < 0.3 else (float(a), float(b))
    if kind == 0:
        return stl.Not(_random_formula(rng, depth - 1, names))
    if kind == 1:
        return stl.And((_random_formula(rng, depth - 1, names),
                        _random_formula(rng, depth - 1, names)))
    if kind == 2:
        return stl.Or((_random_formula(rng, depth - 1, names),
                       _random_formula(rng, depth - 1, names)))
    if kind == 3:
        return stl.Always(_random_formula(rng, depth - 1, names), iv)
    if kind == 4:
        return stl.Eventually(_random_formula(rng, depth - 1, names), iv)
    return stl.Until(_random_formula(rng, depth - 1, names),
                     _random_formula(rng, depth - 1, names), iv)


def test_matches_rtamt_on_random_formulas_and_traces():
    rng = np.random.default_rng(0)
    names = ["p", "q"]
    checked = 0
    with jax.enable_x64(True):
        for _ in range(60):
            phi = _random_formula(rng, 3, names)
            T = int(rng.integers(5, 25))
            signals = {n: rng.normal(size=T) for n in names}
            ref = _rtamt_robustness(phi, signals, names)
            ours = np.asarray(stl.robustness(phi, {k: jnp.asarray(v) for k, v in signals.items()}))
            finite = np.isfinite(ref)
            # rtamt and we agree on where the window is empty (inf), and elsewhere to 1e-6.
            np.testing.assert_array_equal(np.isfinite(ours), finite)
            np.testing.assert_allclose(ours[finite], ref[finite], atol=1e-6, rtol=0)
            checked += int(finite.sum())
    assert checked > 500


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
    phi = stl.hsr_requirements(0.5, 0.1, 2.0)["mission"]
    key = jax.random.PRNGKey(0)
    B, T = 8, 50
    sig = {
        "distance": 1.0 + jax.random.normal(key, (B, T)),
        "corridor_margin": jnp.ones((B, T)),
        "goal_distance": jnp.linspace(1.0, 0.0, T) * jnp.ones((B, 1)),
    }
    batched = jax.jit(jax.vmap(lambda s: stl.robustness(phi, s, 0.1)[0]))(sig)
    loop = [stl.robustness(phi, {k: v[i] for k, v in sig.items()}, 0.1)[0] for i in range(B)]
    np.testing.assert_allclose(batched, loop, atol=1e-6)
    def total(dist):
        rho0 = jax.vmap(lambda s: stl.robustness(phi, s, 0.1)[0])({**sig, "distance": dist})
        return rho0.sum()

    grad = jax.grad(total)(sig["distance"])
    assert bool(jnp.all(jnp.isfinite(grad)))


def test_bad_input_named():
    with pytest.raises(ValueError, match="op"):
        stl.Predicate("d", ">", 0.0)
    with pytest.raises(ValueError, match="'z'"):
        stl.robustness(stl.Predicate("z", ">=", 0.0), {"d": jnp.zeros(3)})
    with pytest.raises(ValueError, match="interval"):
        stl.robustness(stl.Always(stl.Predicate("d", ">=", 0.0), (2.0, 1.0)), {"d": jnp.zeros(3)})
