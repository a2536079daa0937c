"""Elementwise algebra on small vectors and matrices held as tuples of arrays (the exact QP's
closed forms, :mod:`cbfkit_mj.qp.exact`).

Vectors are tuples of ``m <= 3`` arrays; matrices are nested tuples of arrays. Every array has
the shape ``(*batch)`` (per-problem data) or ``(C, *batch)`` (one entry per candidate), so each
operation is one fused elementwise expression, with no small-matrix kernels.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp


# Vectors are tuples of m arrays; matrices are nested tuples of arrays. Every array has the
# shape (*batch) (per-problem data) or (C, *batch) (one entry per candidate).
def _sum(xs):
    return functools.reduce(lambda s, t: s + t, xs)


def _dot(x, y):
    return _sum([a * b for a, b in zip(x, y, strict=True)])


def _cross(x, y):
    return (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])


def _matvec(M, x):
    return tuple(_dot(row, x) for row in M)


def _all(xs):
    return functools.reduce(jnp.logical_and, xs)


def _inverse(P):
    """Inverse of a symmetric ``m x m`` matrix (nested tuples), ``m <= 3``, by the adjugate."""
    m = len(P)
    if m == 1:
        return ((1.0 / P[0][0],),)
    if m == 2:
        det = P[0][0] * P[1][1] - P[0][1] * P[1][0]
        return ((P[1][1] / det, -P[0][1] / det), (-P[1][0] / det, P[0][0] / det))
    c = (_cross(P[1], P[2]), _cross(P[2], P[0]), _cross(P[0], P[1]))
    det = _dot(P[0], c[0])
    return tuple(tuple(c[j][i] / det for j in range(3)) for i in range(3))
