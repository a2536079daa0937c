"""Informed RRT* on 2-D maps of circles and (rotated) rectangles, with path shortcutting.

**Map.** A :class:`World`: a bounding box ``(xmin, xmax, ymin, ymax)`` [m], discs
(:class:`Circle`) and rectangles (:class:`Rectangle`, centre, half extents, angle). A point
``p`` is free for a robot of radius ``r`` [m] when it lies in the box shrunk by ``r`` and at a
distance of at least ``r`` from every obstacle; a segment is free when every point of it is.
Collision checks are exact (no sampling along segments): the distance of a segment to a disc is
the distance of its centre to the segment, less the radius; to a rectangle (in the rectangle's
frame, an axis-aligned box) it is ``-inf`` when the segment meets the box (slab clipping) and
otherwise the
least of the distances of the segment's end points to the box and of the box's corners to the
segment (two disjoint convex polygons are closest at a vertex of one of them).

**Planner** (:func:`plan_rrt_star`). RRT* (nearest neighbour, steer by ``step_size``, choose
the cheapest collision-free parent among the nodes within the shrinking radius
``min(2 step_size, rewire_factor gamma* sqrt(log(n) / n))`` with ``gamma* = 2 sqrt(1.5 A / pi)``
(``A`` the area of the bounds: the constant of asymptotic optimality in 2-D), rewire the near
nodes through the new one, propagating the cost change to their subtrees), with goal biasing
and, once a path is found, informed sampling (uniform in the ellipse of points that can shorten
the best path, foci start and goal; samples outside the box are skipped). Nodes within
``step_size`` of the goal with a free segment to it are goal connections; the best path is the
cheapest of them. If start and goal see each other the straight segment is returned at once.

**Randomness.** Every draw comes from the ``jax.random`` key: iteration ``i`` uses row
``i % BLOCK`` of ``jax.random.uniform(fold_in(key, i // BLOCK), (BLOCK, 5))`` (box sample, unit
disc sample, goal-bias draw), drawn up front. So the same key gives the same path, and a run
of ``I`` iterations is the first ``I`` iterations of any longer run with the same key: the
tree's best cost (``raw_cost``) never increases with more iterations (node costs only decrease
under rewiring and goal connections are only added). The shortcut path (``cost <= raw_cost``)
has no such guarantee: shortcutting a better raw path can, rarely, end longer.

**Shortcutting** (deterministic): from each waypoint, jump to the furthest later waypoint that
is reachable by a free segment (greedy, ``O(K^2)`` checks); then, repeatedly, the interior
waypoints are moved towards the midpoint of their neighbours where the two new segments stay
free and the path gets shorter.

The planner runs on the host in NumPy (float64); results are NumPy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from cbfkit_mj import _validate

BLOCK = 256  # samples per fold_in of the key


@dataclass(frozen=True)
class Circle:
    """A disc obstacle: ``center (2,)`` [m], ``radius > 0`` [m]."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        c = _validate.as_array("Circle.center", self.center, shape=(2,))
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        object.__setattr__(self, "radius", _validate.positive("Circle.radius", self.radius))


@dataclass(frozen=True)
class Rectangle:
    """A rectangle obstacle: ``center (2,)`` [m], ``half_size (2,)`` half extents > 0 [m] along
    its own axes, ``angle`` [rad] of its first axis from the x axis (0: axis-aligned)."""

    center: tuple[float, float]
    half_size: tuple[float, float]
    angle: float = 0.0

    def __post_init__(self) -> None:
        c = _validate.as_array("Rectangle.center", self.center, shape=(2,))
        s = _validate.as_array("Rectangle.half_size", self.half_size, shape=(2,))
        if np.any(s <= 0):
            raise ValueError(f"Rectangle.half_size must be > 0, got {s.tolist()}")
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        object.__setattr__(self, "half_size", (float(s[0]), float(s[1])))
        object.__setattr__(self, "angle", _validate.finite("Rectangle.angle", self.angle))


@dataclass(frozen=True)
class World:
    """A 2-D map: ``bounds = (xmin, xmax, ymin, ymax)`` [m] and obstacles."""

    bounds: tuple[float, float, float, float]
    circles: tuple[Circle, ...] = ()
    rectangles: tuple[Rectangle, ...] = ()

    def __post_init__(self) -> None:
        b = _validate.as_array("World.bounds", self.bounds, shape=(4,))
        if b[1] <= b[0] or b[3] <= b[2]:
            raise ValueError(f"World.bounds must be (xmin, xmax, ymin, ymax), got {b.tolist()}")
        object.__setattr__(self, "bounds", tuple(float(v) for v in b))
        for name, kind in (("circles", Circle), ("rectangles", Rectangle)):
            items = tuple(getattr(self, name))
            for i, o in enumerate(items):
                if not isinstance(o, kind):
                    raise ValueError(
                        f"World.{name}[{i}] must be a {kind.__name__}, got {type(o).__name__}"
                    )
            object.__setattr__(self, name, items)


@dataclass(frozen=True)
class RRTConfig:
    """RRT* settings: ``iterations >= 1`` samples; ``step_size > 0`` [m] steering length;
    ``goal_bias`` in ``[0, 1)``: share of samples at the goal; ``rewire_factor > 0``: the
    rewiring radius in units of the optimality constant (>= 1 for asymptotic optimality);
    ``robot_radius >= 0`` [m]; ``informed``: ellipse sampling once a path exists;
    ``shortcut``: post-process the path; ``smooth_passes >= 0`` of midpoint smoothing."""

    iterations: int = 1500
    step_size: float = 0.75
    goal_bias: float = 0.05
    rewire_factor: float = 1.0
    robot_radius: float = 0.0
    informed: bool = True
    shortcut: bool = True
    smooth_passes: int = 20

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "iterations", _validate.positive_int("iterations", self.iterations)
        )
        object.__setattr__(self, "step_size", _validate.positive("step_size", self.step_size))
        gb = _validate.finite("goal_bias", self.goal_bias)
        if not 0.0 <= gb < 1.0:
            raise ValueError(f"goal_bias must be in [0, 1), got {self.goal_bias!r}")
        object.__setattr__(self, "goal_bias", gb)
        rf = _validate.positive("rewire_factor", self.rewire_factor)
        object.__setattr__(self, "rewire_factor", rf)
        rr = _validate.nonnegative("robot_radius", self.robot_radius)
        object.__setattr__(self, "robot_radius", rr)
        sp = self.smooth_passes
        if isinstance(sp, bool) or not isinstance(sp, int | np.integer) or sp < 0:
            raise ValueError(f"smooth_passes must be an integer >= 0, got {sp!r}")


@dataclass(frozen=True)
class Plan:
    """Result of :func:`plan_rrt_star`.

    ``found``: a path exists in the tree. ``path (K, 2)`` waypoints from start to goal after
    shortcutting (``(0, 2)`` if not found), ``cost`` its length [m] (``inf`` if not found);
    ``raw_path``, ``raw_cost``: the tree's best path; ``nodes (M, 2)``, ``parents (M,)`` the
    tree (root 0 has parent -1); ``costs (M,)`` cost-to-come of the nodes [m].
    """

    found: bool
    path: np.ndarray
    cost: float
    raw_path: np.ndarray
    raw_cost: float
    nodes: np.ndarray = field(repr=False)
    parents: np.ndarray = field(repr=False)
    costs: np.ndarray = field(repr=False)


# --------------------------------------------------------------------------- geometry
def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of points ``p (..., 2)`` to segments ``a, b (..., 2)`` (broadcast)."""
    d = b - a
    dd = np.sum(d * d, axis=-1)
    s = np.clip(np.sum((p - a) * d, axis=-1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[..., None] * d), axis=-1)


def _box_point_distance(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance of points ``p (..., 2)`` (box frame) to the box ``|q_i| <= half_i``."""
    return np.linalg.norm(np.maximum(np.abs(p) - half, 0.0), axis=-1)


def _segment_crosses_box(a: np.ndarray, b: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Whether segments ``a -> b (..., 2)`` (box frame) meet the box (slab clipping)."""
    d = b - a
    t0 = np.zeros(a.shape[:-1])
    t1 = np.ones(a.shape[:-1])
    hit = np.ones(a.shape[:-1], bool)
    for i in range(2):
        small = np.abs(d[..., i]) < 1e-15
        inside = np.abs(a[..., i]) <= half[i]
        hit &= ~small | inside
        di = np.where(small, 1.0, d[..., i])
        ta, tb = (-half[i] - a[..., i]) / di, (half[i] - a[..., i]) / di
        lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
        t0 = np.where(small, t0, np.maximum(t0, lo))
        t1 = np.where(small, t1, np.minimum(t1, hi))
    return hit & (t0 <= t1)


def _to_frame(p: np.ndarray, rect: Rectangle) -> np.ndarray:
    c, s = math.cos(rect.angle), math.sin(rect.angle)
    q = p - np.asarray(rect.center)
    return np.stack([c * q[..., 0] + s * q[..., 1], -s * q[..., 0] + c * q[..., 1]], axis=-1)


def segment_clearance(world: World, a: Any, b: Any) -> np.ndarray:
    """Least distance [m] of segments ``a -> b (..., 2)`` to the obstacles of ``world``
    (``inf`` without obstacles). Negative where a segment enters an obstacle: minus the depth
    for a disc, ``-inf`` for a rectangle (touching its boundary included). Bounds are not
    included."""
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    out = np.full(a.shape[:-1], np.inf)
    for c in world.circles:
        out = np.minimum(out, _point_segment_distance(np.asarray(c.center), a, b) - c.radius)
    for r in world.rectangles:
        half = np.asarray(r.half_size)
        qa, qb = _to_frame(a, r), _to_frame(b, r)
        sx, sy = half
        corners = np.array([[sx, sy], [sx, -sy], [-sx, sy], [-sx, -sy]])
        dist = np.minimum(_box_point_distance(qa, half), _box_point_distance(qb, half))
        for k in corners:
            dist = np.minimum(dist, _point_segment_distance(k, qa, qb))
        out = np.minimum(out, np.where(_segment_crosses_box(qa, qb, half), -np.inf, dist))
    return out


def in_bounds(world: World, p: Any, robot_radius: float = 0.0) -> np.ndarray:
    """Whether points ``p (..., 2)`` lie in the bounds shrunk by ``robot_radius``."""
    p = np.asarray(p, float)
    x0, x1, y0, y1 = world.bounds
    r = robot_radius
    return (
        (p[..., 0] >= x0 + r)
        & (p[..., 0] <= x1 - r)
        & (p[..., 1] >= y0 + r)
        & (p[..., 1] <= y1 - r)
    )


def segment_free(world: World, a: Any, b: Any, robot_radius: float = 0.0) -> np.ndarray:
    """Whether segments ``a -> b (..., 2)`` are collision-free for a robot of ``robot_radius``
    [m] (inside the shrunk bounds and at least ``robot_radius`` from every obstacle)."""
    ok = in_bounds(world, a, robot_radius) & in_bounds(world, b, robot_radius)
    return ok & (segment_clearance(world, a, b) >= robot_radius)


def point_free(world: World, p: Any, robot_radius: float = 0.0) -> np.ndarray:
    """Whether points ``p (..., 2)`` are collision-free (a zero-length segment)."""
    return segment_free(world, p, p, robot_radius)


def path_length(path: Any) -> float:
    """Length [m] of a polyline ``(K, 2)``."""
    p = np.asarray(path, float)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


# --------------------------------------------------------------------------- sampling
def _samples(key: jax.Array, iterations: int) -> np.ndarray:
    """``(iterations, 5)`` uniforms in [0, 1), prefix-stable in ``iterations`` (see module)."""
    blocks = [
        np.asarray(jax.random.uniform(jax.random.fold_in(key, b), (BLOCK, 5)), float)
        for b in range(-(-iterations // BLOCK))
    ]
    return np.concatenate(blocks, axis=0)[:iterations]


def _draw(u, world, r, start, goal, c_best, cfg) -> np.ndarray:
    """The sample of one iteration from its uniforms ``u (5,)``."""
    if u[4] < cfg.goal_bias:
        return goal.copy()
    x0, x1, y0, y1 = world.bounds
    if cfg.informed and np.isfinite(c_best):
        c_min = float(np.linalg.norm(goal - start))
        a = 0.5 * c_best
        b = 0.5 * math.sqrt(max(c_best**2 - c_min**2, 0.0))
        rho, phi = math.sqrt(u[2]), 2.0 * math.pi * u[3]
        e = np.array([a * rho * math.cos(phi), b * rho * math.sin(phi)])
        th = math.atan2(goal[1] - start[1], goal[0] - start[0])
        c, s = math.cos(th), math.sin(th)
        return 0.5 * (start + goal) + np.array([c * e[0] - s * e[1], s * e[0] + c * e[1]])
    return np.array([x0 + r + (x1 - x0 - 2 * r) * u[0], y0 + r + (y1 - y0 - 2 * r) * u[1]])


# --------------------------------------------------------------------------- the planner
def _check_point(name: str, p: Any, world: World, r: float) -> np.ndarray:
    q = _validate.as_array(name, p, shape=(2,))
    if not bool(point_free(world, q, r)):
        raise ValueError(
            f"{name} {q.tolist()} is not free: outside the bounds shrunk by robot_radius={r} or "
            "within robot_radius of an obstacle (no path exists)"
        )
    return q


def _trace(parents: np.ndarray, nodes: np.ndarray, i: int, goal: np.ndarray) -> np.ndarray:
    out = [goal]
    while i >= 0:
        out.append(nodes[i])
        i = int(parents[i])
    return np.array(out[::-1])


def shortcut_path(world: World, path: Any, robot_radius: float = 0.0, passes: int = 20):
    """Shorten a free polyline ``(K, 2)`` (see the module docstring); returns ``(K', 2)``, free
    for ``robot_radius``, same end points, length never larger."""
    p = np.asarray(path, float)
    if len(p) <= 2:
        return p.copy()
    out, i = [p[0]], 0
    while i < len(p) - 1:
        j = len(p) - 1
        ok = segment_free(world, p[i], p[i + 1 :], robot_radius)  # (K - i - 1,)
        j = i + 1 + int(np.nonzero(ok)[0].max()) if ok.any() else i + 1
        out.append(p[j])
        i = j
    q = np.array(out)
    for _ in range(passes):
        moved = False
        for k in range(1, len(q) - 1):
            cand = 0.5 * q[k] + 0.25 * (q[k - 1] + q[k + 1])
            old = np.linalg.norm(q[k] - q[k - 1]) + np.linalg.norm(q[k + 1] - q[k])
            new = np.linalg.norm(cand - q[k - 1]) + np.linalg.norm(q[k + 1] - cand)
            if new < old - 1e-12 and bool(
                np.all(
                    segment_free(
                        world, np.stack([q[k - 1], cand]), np.stack([cand, q[k + 1]]), robot_radius
                    )
                )
            ):
                q[k] = cand
                moved = True
        if not moved:
            break
    return q


def plan_rrt_star(
    world: World, start: Any, goal: Any, key: jax.Array, config: RRTConfig | None = None
) -> Plan:
    """Plan a collision-free path from ``start (2,)`` to ``goal (2,)`` [m] on ``world``.

    ``key``: a ``jax.random`` key (every random draw comes from it). Raises ``ValueError`` when
    ``start`` or ``goal`` is not free (no path can exist); a path not found within
    ``config.iterations`` gives ``Plan(found=False, path (0, 2), cost=inf)``.
    """
    cfg = RRTConfig() if config is None else config
    if not isinstance(cfg, RRTConfig):
        raise ValueError(f"config must be an RRTConfig, got {type(cfg).__name__}")
    if not isinstance(world, World):
        raise ValueError(f"world must be a World, got {type(world).__name__}")
    r = cfg.robot_radius
    s = _check_point("start", start, world, r)
    g = _check_point("goal", goal, world, r)
    U = _samples(key, cfg.iterations)
    x0, x1, y0, y1 = world.bounds
    gamma_star = cfg.rewire_factor * 2.0 * math.sqrt(1.5 * (x1 - x0) * (y1 - y0) / math.pi)
    M = cfg.iterations + 1
    nodes = np.zeros((M, 2))
    parents = np.full(M, -1, np.int64)
    costs = np.zeros(M)
    children: list[list[int]] = [[]]
    nodes[0] = s
    n = 1
    goal_links: list[int] = []
    c_best, i_best = np.inf, -1
    if bool(segment_free(world, s, g, r)):  # the straight line is the optimum
        goal_links.append(0)
        c_best, i_best = float(np.linalg.norm(g - s)), 0
    for it in range(cfg.iterations):
        if i_best == 0:
            break
        x = _draw(U[it], world, r, s, g, c_best, cfg)
        if not bool(in_bounds(world, x, r)):
            continue
        d2 = np.sum((nodes[:n] - x) ** 2, axis=1)
        near_i = int(np.argmin(d2))
        dist = math.sqrt(d2[near_i])
        if dist < 1e-9:
            continue
        if dist > cfg.step_size:
            x = nodes[near_i] + (x - nodes[near_i]) * (cfg.step_size / dist)
        if not bool(segment_free(world, nodes[near_i], x, r)):
            continue
        radius = min(2 * cfg.step_size, gamma_star * math.sqrt(math.log(n + 1) / (n + 1)))
        dn = np.linalg.norm(nodes[:n] - x, axis=1)
        near = np.nonzero(dn <= max(radius, 1e-12))[0]
        near = np.union1d(near, [near_i])
        free = segment_free(world, nodes[near], x[None], r)
        cand = near[free]
        via = costs[cand] + dn[cand]
        parent = int(cand[np.argmin(via)])
        new = n
        nodes[new], parents[new], costs[new] = x, parent, float(np.min(via))
        children[parent].append(new)
        children.append([])
        n += 1
        # rewire the near nodes through the new one where that is cheaper
        others = near[free & (near != parent)]
        better = others[costs[new] + dn[others] < costs[others] - 1e-12]
        for j in better:
            j = int(j)
            delta = costs[new] + dn[j] - costs[j]
            children[int(parents[j])].remove(j)
            parents[j] = new
            children[new].append(j)
            stack = [j]
            while stack:
                k = stack.pop()
                costs[k] += delta
                stack.extend(children[k])
        if np.linalg.norm(g - x) <= cfg.step_size and bool(segment_free(world, x, g, r)):
            goal_links.append(new)
        if goal_links:
            links = np.asarray(goal_links)
            tot = costs[links] + np.linalg.norm(nodes[links] - g, axis=1)
            k = int(np.argmin(tot))
            c_best, i_best = float(tot[k]), int(links[k])
    nodes, parents, costs = nodes[:n].copy(), parents[:n].copy(), costs[:n].copy()
    if i_best < 0:
        empty = np.zeros((0, 2))
        return Plan(False, empty, math.inf, empty, math.inf, nodes, parents, costs)
    raw = _trace(parents, nodes, i_best, g)
    path = shortcut_path(world, raw, r, cfg.smooth_passes) if cfg.shortcut else raw.copy()
    return Plan(True, path, path_length(path), raw, path_length(raw), nodes, parents, costs)


def obstacles_as_arrays(world: World) -> dict[str, np.ndarray]:
    """The obstacles as arrays (for plotting or batched checks): ``circles (C, 3)`` rows
    ``[cx, cy, r]``, ``rectangles (Q, 5)`` rows ``[cx, cy, hx, hy, angle]``."""
    circ = np.array([[*c.center, c.radius] for c in world.circles]).reshape(-1, 3)
    rect = np.array([[*q.center, *q.half_size, q.angle] for q in world.rectangles]).reshape(-1, 5)
    return {"circles": circ, "rectangles": rect}


def make_world(
    bounds: Sequence[float],
    circles: Sequence[tuple[Sequence[float], float]] = (),
    rectangles: Sequence[tuple] = (),
) -> World:
    """A :class:`World` from plain data: ``circles`` as ``(center, radius)``, ``rectangles`` as
    ``(center, half_size)`` or ``(center, half_size, angle)``."""
    return World(
        tuple(bounds),
        tuple(Circle(tuple(c), r) for c, r in circles),
        tuple(Rectangle(tuple(q[0]), tuple(q[1]), *q[2:]) for q in rectangles),
    )


__all__ = [
    "BLOCK",
    "Circle",
    "Plan",
    "RRTConfig",
    "Rectangle",
    "World",
    "in_bounds",
    "make_world",
    "obstacles_as_arrays",
    "path_length",
    "plan_rrt_star",
    "point_free",
    "segment_clearance",
    "segment_free",
    "shortcut_path",
]
