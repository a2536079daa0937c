"""Test-session setup, before any test module starts JAX.

XLA's CPU backend runs Eigen's intra-op thread pool by default; the tests run as two pytest
workers on two cores, where that pool only oversubscribes, and the batched qpax programs (the
MPC planner's QPs under ``vmap``) can stall in it on a loaded machine (see
``benchmarks/bench_mpc.py``). The flag keeps each worker's Eigen single-threaded.
"""

from __future__ import annotations

import os

if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()
