"""Exceptions of the controller core, and the matrix check the config layer shares with it
(kept here so that the config layer, and through it the SITL, never imports the control laws)."""

import math
from collections.abc import Sequence


class ClassConditionError(ValueError):
    """A parameter set violates a condition of class CC, TDC or RC.

    The message names the condition and, where it applies, the vehicle (1-based id).
    """


def symmetric_pd(name: str, K: Sequence[float] | Sequence[Sequence[float]]) -> tuple[float, ...]:
    """Accept a diagonal (3 numbers) or a full 3x3 gain; return a row-major 9-tuple, checked SPD."""
    flat: list[float]
    if len(K) == 3 and all(isinstance(k, (int, float)) for k in K):
        flat = [float(K[0]), 0.0, 0.0, 0.0, float(K[1]), 0.0, 0.0, 0.0, float(K[2])]
    elif len(K) == 3 and all(len(row) == 3 for row in K):  # type: ignore[arg-type]
        flat = [float(K[r][c]) for r in range(3) for c in range(3)]  # type: ignore[index]
    else:
        raise ClassConditionError(f"{name}: expected 3 diagonal entries or a 3x3 matrix, got {K!r}")
    if not all(math.isfinite(k) for k in flat):
        raise ClassConditionError(f"{name}: entries must be finite, got {flat}")
    for r, c in ((0, 1), (0, 2), (1, 2)):
        if flat[3 * r + c] != flat[3 * c + r]:
            raise ClassConditionError(f"{name}: must be symmetric (entry [{r}][{c}] != [{c}][{r}])")
    # Sylvester's criterion on the leading minors.
    m1 = flat[0]
    m2 = flat[0] * flat[4] - flat[1] * flat[3]
    m3 = (
        flat[0] * (flat[4] * flat[8] - flat[5] * flat[7])
        - flat[1] * (flat[3] * flat[8] - flat[5] * flat[6])
        + flat[2] * (flat[3] * flat[7] - flat[4] * flat[6])
    )
    if not (m1 > 0 and m2 > 0 and m3 > 0):
        raise ClassConditionError(f"{name}: must be positive definite, got {flat}")
    return tuple(flat)
