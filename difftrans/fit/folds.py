"""Cross-validation folds by light: every light is held out (scored) exactly once.

Lights are ranked by the angle between the directions from the object's centre to the light and
to the camera (:func:`difftrans.fit.scoring.light_angles`) and dealt to the K folds in a
boustrophedon (0, 1, …, K−1, K−1, …, 1, 0, …), so each fold's held-out lights span the
directions: with 8 ring lights and 4 folds, each fold holds out one front-ish and one back-ish
light (a front and a back, two 45°/135° pairs, the two sides).
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError

__all__ = ["make_folds"]


def make_folds(names, angles, k: int) -> tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]:
    """K (training lights, held-out lights) pairs; K is clipped to the number of lights.

    Raises:
        ValueError: fewer than 2 lights, or K < 2.
    """
    names = tuple(names)
    n = len(names)
    if n < 2:
        raise FieldError("folds", "cross-validation needs at least 2 lights.")
    if k < 2:
        raise FieldError("folds", f"need >= 2 folds, got {k}.")
    k = min(int(k), n)
    order = np.argsort(np.asarray(angles, float), kind="stable")
    fold_of = np.empty(n, int)
    for rank, i in enumerate(order):
        r = rank % (2 * k)
        fold_of[i] = r if r < k else 2 * k - 1 - r
    out = []
    for f in range(k):
        held = tuple(names[i] for i in range(n) if fold_of[i] == f)
        train = tuple(names[i] for i in range(n) if fold_of[i] != f)
        out.append((train, held))
    return tuple(out)
