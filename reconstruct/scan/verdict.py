"""The scan's verdict: whether a converged reconstruction is usable, and if not why (the one place where a
scan is refused; the statuses are :mod:`reconstruct.geometry.status`'s)."""

from __future__ import annotations

from reconstruct.geometry.status import AMBIGUOUS, BEHIND_CAMERA, OK, UNCERTAIN
from reconstruct.scan.depth import AMBIGUOUS_CHI2, ambiguous


#: a structure whose points' standard deviation (``ScanResult.point_sigma``) exceeds this fraction of
#: its size is not determined by the data. Generous: on the paper's sphere test, 8 frames of 1
#: degree at 1 px (seed 0), it is 35 % with free motion (which is ``ambiguous`` there) and 26 % on the
#: turntable (it scales with the noise)
UNCERTAIN_REL = 0.5


def usability(stages: list, behind: int, point_sigma: float, size: float) -> tuple[str, str]:
    """``(status, reason)`` of a converged reconstruction: ``("ok", "")``, or why it is not usable.

    Parameters
    ----------
    stages : the stage dicts of :func:`reconstruct` (``reflection`` from :func:`reflection_verdict`).
    behind : observations behind the camera at the solution.
    point_sigma, size : :class:`ScanResult`'s, scene units.

    Returns
    -------
    ``behind_camera`` (a scene behind the camera is no solution), ``ambiguous`` (a depth check of a
    stage not ``superseded`` is :func:`ambiguous`),
    ``uncertain`` (``point_sigma > UNCERTAIN_REL * size``; NaN passes), in that order, else ``ok``.
    """
    if behind:
        return BEHIND_CAMERA, f"{behind} observations behind the camera"
    for k, s in enumerate(stages):
        v = s.get("reflection")
        if not s.get("superseded") and ambiguous(v):
            return AMBIGUOUS, (f"ambiguous depth: in stage {k} ({s['n_frames']} frames) a depth-reversed "
                               f"structure {100 * v['gap_rel']:.0f} % of the size away fits the tracks as "
                               f"well (chi-square {v['chi2_gap']:.2g} apart, < {AMBIGUOUS_CHI2:g}); more "
                               f"rotation or a wider view would decide it")
    if point_sigma > UNCERTAIN_REL * size:
        return UNCERTAIN, (f"uncertain: the points' standard deviation {point_sigma:.3g} is "
                           f"{100 * point_sigma / size:.0f} % of the structure's size {size:.3g} "
                           f"(> {100 * UNCERTAIN_REL:g} %)")
    return OK, ""
