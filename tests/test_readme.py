"""The README's tour runs as written and does what it says (safe, reaches the goal)."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_tour_runs_and_is_safe():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python block"
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)  # noqa: S102
    x = np.asarray(scope["x"])
    assert x.shape == (1000, 4)
    clearance = np.hypot(x[:, 0] - 0.9, x[:, 1] - 1.0) - 0.5
    # the rectified barrier's guarantee, up to the Euler error bounded in test_paper_example
    assert clearance.min() > -1e-3
    assert np.abs(x[:, 2]).max() <= 1.0 + 1e-2
    # the nominal law a = kp (d - v) approaches the goal exponentially: within 10 s, < 0.3 m of
    # the initial 5.7 m remain (the same check as the paper's example in test_paper_example)
    d = np.hypot(x[:, 0] + 2.0, x[:, 1] + 2.0)
    assert d[-1] < 0.3 and d[-1] < d[500] < d[0]
