"""Numerical helpers shared by the tests."""

from __future__ import annotations

import numpy as np


def random_poses(rng, home, n, spread=(0.03, 0.03, 0.15)):
    """Reachable poses around the home pose (within +-30 mm, +-0.15 rad)."""
    return home + rng.uniform(-1, 1, size=(n, 3)) * np.asarray(spread)


def central_difference(fun, x, h=1e-6):
    """Jacobian of fun at x by central differences (columns = inputs)."""
    x = np.asarray(x, float)
    f0 = np.asarray(fun(x), float).ravel()
    jac = np.zeros((f0.size, x.size))
    for k in range(x.size):
        dx = np.zeros_like(x)
        dx[k] = h
        jac[:, k] = (np.asarray(fun(x + dx), float).ravel() - np.asarray(fun(x - dx), float).ravel()) / (2 * h)
    return jac


def undocumented_columns(columns, page: str = "docs/results.md") -> list[str]:
    """The time-series ``columns`` that docs/results.md's tables do not name: a documented
    name is a backticked token of a table's first cell, where ``{i}`` stands for the leg 1..3, ``*``
    for any ending (``pose_*``) and ``_{i}_`` for ``_1_`` ... ``_3_``."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / page).read_text(encoding="utf-8")
    names = [
        token
        for line in text.splitlines()
        if line.startswith("| `")
        for token in re.findall(r"`([^`]+)`", line.split("|")[1])
    ]
    patterns = [re.compile(re.escape(n).replace(r"\{i\}", "[123]").replace(r"\*", ".*") + "$") for n in names]
    return [c for c in columns if not any(p.match(c) for p in patterns)]
