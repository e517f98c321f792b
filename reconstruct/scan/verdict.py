"""The scan's verdict: whether a reconstruction is usable and which frames get an angle, and if not
why (the one place where a scan is refused; the statuses are :mod:`reconstruct.geometry.status`'s).

:func:`usability` is the solve's own refusal (``behind_camera``, ``ambiguous``, ``uncertain``);
the rest (issue 14) is computed from evidence for every scan (points, segments, both) by small
pure functions over the solved model and its observations:

* **fit** (:func:`fit_figures`, :func:`fit_refusal`): the whitened residuals of the observations in
  use against the stated noise, ``chi2 / dof``. A fit whose noise is more than
  ``FIT_MAX_SIGMA_RATIO`` times the stated one is not usable (the model or the tracks are wrong: a
  wrong camera, a non-rigid scene, tracks sliding along contours), nor one that rejected more than
  ``MAX_REJECTED_FRACTION`` of its observations. Without a stated noise the command's default
  (1 px, what the trackers deliver and more: 0.1-0.8 px measured, docs/tracking.md) stands in.
* **support per frame** (:func:`frame_support`): a frame whose motion rests on fewer than
  ``MIN_FRAME_POINTS`` points in use, or on points clustered in a small part of the image, gets no
  angle (None, with the reason): its standard deviation says how well the points it has fix it, not
  whether they are right, and with so few of them no outlier can be outvoted.
* **honest sigmas** (:func:`split_half_ratio`): each frame's motion re-estimated from two halves of
  its points (points and camera held at the solution); the RMS of the halves' difference over its
  predicted standard deviation is 1 for an honest noise model. It is reported, and the reported
  angle sigmas are multiplied by it when it exceeds 1.
* **turntable consistency** (:func:`turn_consistency`): the angles of the frames with support turn
  one way (a step against the turn by more than 3 sigma refuses the scan), and no frame is off the
  smooth turn: a frame whose steps in and out are both more than ``STEP_OUTLIER_SPREADS`` robust
  spreads of the steps and ``STEP_OUTLIER_SIGMAS`` of their sigma from the median step, in opposite
  directions, gets no angle; more than ``MAX_FRAMES_WITHOUT_ANGLE`` of the frames without an angle
  refuse the scan. The total turn against the tracks' closure is not checked here (it needs the
  loop closure's matches between the last and the first frames).

The depth check itself is :mod:`reconstruct.scan.depth` (it needs both branches).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reconstruct.engine.layout import Layout
from reconstruct.geometry.status import AMBIGUOUS, BEHIND_CAMERA, OK, UNCERTAIN
from reconstruct.scan.depth import AMBIGUOUS_CHI2, ambiguous
from reconstruct.scan.sigmas import covariance_solve, fitted_noise, point_sigma_median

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


POOR_FIT, TOO_MANY_REJECTED, TOO_FEW_FRAMES, INCONSISTENT_TURN = (
    "poor_fit", "too_many_rejected", "too_few_frames", "inconsistent_turn")
#: a fit whose noise (sqrt of chi2/dof at the stated sigma) exceeds this many stated sigmas is not
#: described by the model: an honest noise model gives 1 +- sqrt(1/(2 dof)), a few hundredths with
#: hundreds of observations; real runs that were wrong showed RMS 2-5 px at a stated 1 px (a noise
#: of 1.4-3.5 px per coordinate), right ones 0.16-0.44 px
FIT_MAX_SIGMA_RATIO = 1.25
#: the 3-sigma pass rejects ~1 % of Gaussian observations; a real tracker's outliers add some (9 %
#: on the Oxford dinosaur, a right scan); beyond a quarter the model does not describe the tracks
MAX_REJECTED_FRACTION = 0.25
#: points in use a frame's motion needs: with fewer, one wrong track among them cannot be outvoted
#: (turntable: one angle, 9 redundant coordinates; free: six numbers, 4 redundant); the Middlebury
#: ring's wrong frames rested on 1-3 points
MIN_FRAME_POINTS = {"turntable": 5, "rigid": 5}
#: tracks that must span a cut between frames for the runs on either side to share one motion: the
#: fewest with redundancy over the relative motion (turntable one angle: 3, two that agree outvote a
#: third; free six numbers: 4, a fourth point resolves P3P's ambiguity)
MIN_LINK_TRACKS = {"turntable": 3, "rigid": 4}
#: a frame whose points spread (RMS distance from their centroid in the image) less than this
#: fraction of the median frame's spread rests on one clustered patch
MIN_SPREAD_REL = 0.15
#: a step is off the smooth turn when it is this many robust spreads (MAD * 1.4826) of all steps
#: away from the median step ...
STEP_OUTLIER_SPREADS = 5.0
#: ... and this many of its own standard deviations
STEP_OUTLIER_SIGMAS = 3.0
#: a scan with more of its frames than this without an angle is refused
MAX_FRAMES_WITHOUT_ANGLE = 0.25
#: a segment is reported when this many frames see both its endpoints in use
MIN_SEGMENT_FRAMES = 3


@dataclass
class Verdict:
    """The verdict of one scan.

    Attributes
    ----------
    usable : bool
    status : "ok" or the first refusal's code.
    reasons : list of str, refusals first, then notes (frames without an angle).
    no_angle : {model frame index: why}, frames that get no angle.
    figures : dict of the evidence (``chi2_dof``, ``fitted_sigma_px``, ``stated_sigma_px``,
        ``rejected_fraction``, ``split_half_ratio``, ``steps``).
    """

    usable: bool
    status: str
    reasons: list = field(default_factory=list)
    no_angle: dict = field(default_factory=dict)
    figures: dict = field(default_factory=dict)
    unsupported_segments: list = field(default_factory=list)

    def to_json(self, frame_ids=None) -> dict:
        ids = (lambda j: int(j)) if frame_ids is None else (lambda j: int(frame_ids[j]))
        return {"usable": self.usable, "status": self.status, "reasons": list(self.reasons),
                "frames_without_angle": {str(ids(j)): why for j, why in sorted(self.no_angle.items())},
                "segments_not_reported": list(self.unsupported_segments),
                "figures": {k: _plain(v) for k, v in self.figures.items()}}


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


# -- (a) the fit ------------------------------------------------------------------------------------

def fit_figures(whitened: np.ndarray, used: np.ndarray, n_active: int, stated_sigma_px: float) -> dict:
    """``chi2_dof`` and ``fitted_sigma_px`` of the observations in use.

    Parameters
    ----------
    whitened : (N, k) residuals whitened by the stated noise.
    used : (N,) bool, not rejected.
    n_active : int, estimated parameters.
    stated_sigma_px : float, the stated noise in pixels (the whitening's scale).

    Returns
    -------
    dict: ``chi2_dof`` (sum of squares over ``k N_used - n_active``; NaN without redundancy),
    ``fitted_sigma_px`` (``sqrt(chi2_dof) * stated_sigma_px``), ``stated_sigma_px``, ``dof``,
    ``rejected_fraction``.
    """
    r = whitened[used]
    dof = r.size - int(n_active)
    chi2 = float(np.sum(r ** 2) / dof) if dof > 0 else float("nan")
    return {"chi2_dof": chi2, "fitted_sigma_px": float(np.sqrt(chi2) * stated_sigma_px),
            "stated_sigma_px": float(stated_sigma_px), "dof": int(dof),
            "rejected_fraction": float(1.0 - np.mean(used)) if used.size else float("nan")}


def fit_refusal(figures: dict) -> tuple[str, str] | None:
    """``(code, reason)`` when the fit is far above its noise or rejected too much, else None."""
    ratio = np.sqrt(figures["chi2_dof"]) if np.isfinite(figures["chi2_dof"]) else np.inf
    if ratio > FIT_MAX_SIGMA_RATIO:
        return POOR_FIT, (f"poor fit: the residuals show a noise of {figures['fitted_sigma_px']:.3g} px, "
                          f"{ratio:.2g} times the stated {figures['stated_sigma_px']:.3g} px (chi2/dof "
                          f"{figures['chi2_dof']:.3g}, > {FIT_MAX_SIGMA_RATIO ** 2:.3g}): the model does not "
                          "describe the tracks (wrong camera, tracks off the object, or --sigma too small)")
    if figures["rejected_fraction"] > MAX_REJECTED_FRACTION:
        return TOO_MANY_REJECTED, (f"{100 * figures['rejected_fraction']:.0f} % of the observations were "
                                   f"rejected as outliers (> {100 * MAX_REJECTED_FRACTION:g} %): the "
                                   "model does not describe the tracks")
    return None


# -- (b) support per frame --------------------------------------------------------------------------

def frame_support(iframe: np.ndarray, ipoint: np.ndarray, uv: np.ndarray, used: np.ndarray,
                  n_frames: int, motion: str, fixed: np.ndarray | None = None) -> dict:
    """``{frame: why}`` for the frames whose motion rests on too few or too clustered points.

    Parameters
    ----------
    iframe, ipoint : (N,) model frame and point of each observation; uv : (N, 2) pixels.
    used : (N,) bool, observations not rejected.
    n_frames : int; motion : "turntable" or "rigid" (free).
    fixed : (n_frames,) bool or None, frames whose motion is not estimated (the gauge frame): never
        listed.
    """
    need = MIN_FRAME_POINTS["turntable" if motion == "turntable" else "rigid"]
    counts = np.zeros(n_frames, np.int64)
    spread = np.zeros(n_frames)
    for j in range(n_frames):
        sel = used & (iframe == j)
        counts[j] = np.unique(ipoint[sel]).size
        if sel.sum() >= 2:
            x = uv[sel] - uv[sel].mean(0)
            spread[j] = float(np.sqrt(np.mean(np.sum(x ** 2, axis=1))))
    typical = float(np.median(spread[counts >= need])) if np.any(counts >= need) else 0.0
    out = {}
    for j in range(n_frames):
        if fixed is not None and fixed[j]:
            continue
        if counts[j] < need:
            out[j] = f"rests on {counts[j]} points (< {need})"
        elif spread[j] < MIN_SPREAD_REL * typical:
            out[j] = (f"its {counts[j]} points cluster within {spread[j]:.3g} px (RMS), under "
                      f"{100 * MIN_SPREAD_REL:g} % of a typical frame's {typical:.3g} px")
    return out


def weak_links(iframe: np.ndarray, ipoint: np.ndarray, used: np.ndarray, have: np.ndarray,
               motion: str, frame_id: np.ndarray) -> dict:
    """``{frame: why}`` for the frames outside the largest run of frames held together by tracks.

    Between two consecutive frames with an angle, ``a < b``, the tracks that span the cut (seen in
    use in a frame with an angle up to ``a`` and in one from ``b`` on) are all that tie the frames
    after it to those before: with fewer than ``MIN_LINK_TRACKS`` of them the two runs' relative
    angle rests on those few however well each run is fixed (the Middlebury ring with the
    monotonicity tracker: cuts spanned by 1 and 2 tracks; a step across two weak frames 1.6 deg off
    at a sigma of 0.4). The frames split into runs at such cuts; the run with most frames keeps its
    angles. ``frame_id (F,)``
    names the frames in the reasons.
    """
    need = MIN_LINK_TRACKS["turntable" if motion == "turntable" else "rigid"]
    idx = np.flatnonzero(have)
    if idx.size < 2:
        return {}
    sel = used & have[iframe]
    n_points = int(ipoint.max()) + 1 if ipoint.size else 0
    first = np.full(n_points, np.iinfo(np.int64).max)
    last = np.full(n_points, -1)
    np.minimum.at(first, ipoint[sel], iframe[sel])
    np.maximum.at(last, ipoint[sel], iframe[sel])
    run = np.zeros(idx.size, np.int64)
    cuts = {}
    for k in range(1, idx.size):
        a, b = idx[k - 1], idx[k]
        n = int(np.sum((first <= a) & (last >= b)))
        run[k] = run[k - 1] + (n < need)
        if n < need:
            cuts[run[k]] = (int(a), int(b), n)
    if run[-1] == 0:
        return {}
    sizes = np.bincount(run)
    keep = int(np.argmax(sizes))
    out = {}
    for k in np.flatnonzero(run != keep):
        r = run[k]
        a, b, n = cuts[r + 1] if r < keep else cuts[r]
        out[int(idx[k])] = (f"tied to the other frames by {n} tracks only (< {need}) across the cut "
                            f"between frames {frame_id[a]} and {frame_id[b]}")
    return out


# -- (c) honest sigmas --------------------------------------------------------------------------------

def split_half_ratio(model, params, used: np.ndarray, noise: float, skip=(),
                     groups: np.ndarray | None = None) -> float:
    """RMS over frames of the difference of a frame's angle from two halves of its points, over its
    predicted standard deviation (1 for an honest noise model; NaN when no frame can be split).

    Turntable motion only (one angle per frame). Each half is one Gauss-Newton step from the
    solution with the points and globals held (the joint solution is the optimum of all points
    together, so the step is the half's own estimate to first order). ``noise`` scales the whitened
    residuals' stated sigma to the fitted one (``reconstruct.scan.sfm.fitted_noise``), so the ratio
    tests the noise model's shape across frames, not its level. Frames in ``skip`` are left out.
    ``groups (n_points,)`` keeps points of one group in one half (a segment's two endpoints).
    """
    if model.motion != "turntable":
        return float("nan")
    ev = model.evaluate(params, jacobians=True)
    r, J = ev.residuals, ev.J_frame[..., 0]            # (N, 2), (N, 2) d r / d theta_j
    z = []
    for j in range(model.n_frames):
        if j in skip or not model.frame_active[j].any():
            continue
        sel = np.flatnonzero(used & (model.iframe == j))
        g = model.ipoint[sel] if groups is None else groups[model.ipoint[sel]]
        pts = np.unique(g)
        if pts.size < 2 * MIN_FRAME_POINTS["turntable"]:
            continue
        half = np.isin(g, pts[::2])
        est = []
        for part in (sel[half], sel[~half]):
            info = float(np.sum(J[part] ** 2))
            est.append((-float(np.sum(J[part] * r[part])) / info, noise ** 2 / info))
        (a, va), (b, vb) = est
        z.append((a - b) / np.sqrt(va + vb))
    return float(np.sqrt(np.mean(np.square(z)))) if z else float("nan")


# -- (d) turntable consistency ------------------------------------------------------------------------

def turn_consistency(angles_deg: np.ndarray, sigma_deg: np.ndarray, frame_id: np.ndarray,
                     have: np.ndarray) -> tuple[dict, list, dict]:
    """Frames off the smooth turn, steps against the turn, and the figures of the steps.

    Parameters
    ----------
    angles_deg, sigma_deg : (F,) per model frame (sigma NaN: none).
    frame_id : (F,) frame ids (steps are per unit of frame id, so a frame without an angle between
        two others is spanned).
    have : (F,) bool, frames with an angle so far.

    Returns
    -------
    ``({frame: why}, reversed, figures)``. A step is *off* when it is ``STEP_OUTLIER_SPREADS``
    robust spreads of the steps and ``STEP_OUTLIER_SIGMAS`` of its own sigma from the median step.
    A frame whose step in and step out are both off, in opposite directions, is off the smooth turn
    (its angle alone is wrong): it gets no angle, worst first, and the steps are taken again.
    A single step off is a change of pace (a turntable may start with another step: the Middlebury
    ring's first is 5 deg, then 7.8): listed in ``figures["steps_off"]``, not refused. ``reversed``
    lists the steps (frame id pairs) against the turn's sense by more than their 3 sigma.
    """
    have = have.copy()
    out = {}
    s = np.where(np.isfinite(sigma_deg), sigma_deg, 0.0)
    figures, reverse = {}, []
    for _ in range(int(np.sum(have))):
        idx = np.flatnonzero(have)
        if idx.size < 3:
            break
        gap = np.diff(frame_id[idx]).astype(float)
        step = np.diff(angles_deg[idx]) / gap
        step_sigma = np.hypot(s[idx[1:]], s[idx[:-1]]) / gap
        med = float(np.median(step))
        spread = 1.4826 * float(np.median(np.abs(step - med)))
        dev = step - med
        off = (np.abs(dev) > STEP_OUTLIER_SPREADS * spread) & (np.abs(dev) > STEP_OUTLIER_SIGMAS * step_sigma)
        against = np.sign(med) * step < -STEP_OUTLIER_SIGMAS * step_sigma
        reverse = [(int(frame_id[idx[k]]), int(frame_id[idx[k + 1]])) for k in np.flatnonzero(against)]
        figures = {"median_step_deg": med, "step_spread_deg": spread,
                   "steps_off": [(int(frame_id[idx[k]]), int(frame_id[idx[k + 1]]), float(dev[k]))
                                 for k in np.flatnonzero(off)]}
        spike = off[:-1] & off[1:] & (np.sign(dev[:-1]) != np.sign(dev[1:]))
        if not spike.any():
            break
        size = np.minimum(np.abs(dev[:-1]), np.abs(dev[1:]))
        k = int(np.argmax(np.where(spike, size, -np.inf)))
        j = int(idx[k + 1])
        out[j] = (f"off the smooth turn: its steps in and out, {step[k]:.3g} and {step[k + 1]:.3g} "
                  f"deg/frame, are {dev[k]:+.3g} and {dev[k + 1]:+.3g} deg from the median step "
                  f"{med:.3g} (spread {spread:.2g})")
        have[j] = False
    return out, reverse, figures


# -- the verdict -------------------------------------------------------------------------------------

def assess(model, params, rejected: np.ndarray, stated_sigma_px: float, noise: float,
           angles_deg: np.ndarray | None = None, sigma_deg: np.ndarray | None = None,
           frame_id: np.ndarray | None = None, refusal: tuple[str, str] | None = None,
           groups: np.ndarray | None = None) -> Verdict:
    """The verdict of a solved scan.

    Parameters
    ----------
    model : reconstruct.geometry.model.TurntableModel at the solution (whitened by the stated noise);
        params : its Params.
    rejected : (N,) bool, the 3-sigma pass's.
    stated_sigma_px : the noise the whitening states (``--sigma`` or the tracks' own; pixels).
    noise : the fitted noise in units of the stated one (``reconstruct.scan.sfm.fitted_noise``).
    angles_deg, sigma_deg : (F,) per model frame, or None (free motion of segments: no angles).
    frame_id : (F,) frame ids, default ``0..F-1``.
    refusal : ``(code, reason)`` the solve already found (``reconstruct.scan.sfm.usability``), or None.
    groups : (n_points,) or None, :func:`split_half_ratio`'s.

    Returns
    -------
    Verdict
    """
    F = model.n_frames
    frame_id = np.arange(F) if frame_id is None else np.asarray(frame_id)
    used = ~np.asarray(rejected, bool)
    ev = model.evaluate(params, jacobians=False)
    figures = fit_figures(ev.residuals, used, Layout(model).n_active, stated_sigma_px)
    refusals = [refusal] if refusal else []
    fit = fit_refusal(figures)
    if fit:
        refusals.append(fit)
    fixed = ~model.frame_active.any(axis=1)
    no_angle = frame_support(model.iframe, model.ipoint, model.uv, used, F, model.motion, fixed)
    have = np.ones(F, bool)
    have[list(no_angle)] = False
    no_angle.update(weak_links(model.iframe, model.ipoint, used, have, model.motion, frame_id))
    ratio = split_half_ratio(model, params, used, noise, skip=set(no_angle), groups=groups)
    figures["split_half_ratio"] = ratio
    if angles_deg is not None:
        sig = np.full(F, np.nan) if sigma_deg is None else np.asarray(sigma_deg, float)
        sig = sig * max(1.0, ratio if np.isfinite(ratio) else 1.0)
        have = np.ones(F, bool)
        have[list(no_angle)] = False
        off, reverse, figures["steps"] = turn_consistency(np.asarray(angles_deg, float), sig,
                                                          frame_id, have)
        no_angle.update(off)
        if reverse:
            refusals.append((INCONSISTENT_TURN, f"the turn reverses: {len(reverse)} steps go against "
                             f"it by more than {STEP_OUTLIER_SIGMAS:g} sigma (first: frames "
                             f"{reverse[0][0]} to {reverse[0][1]})"))
    n_without = len(no_angle)
    figures["frames_without_angle"] = n_without
    if F - n_without < 3:
        refusals.append((TOO_FEW_FRAMES, f"only {F - n_without} of {F} frames have an angle"))
    elif n_without > MAX_FRAMES_WITHOUT_ANGLE * F:
        refusals.append((INCONSISTENT_TURN if angles_deg is not None else TOO_FEW_FRAMES,
                         f"{n_without} of {F} frames get no angle (> {100 * MAX_FRAMES_WITHOUT_ANGLE:g} %): "
                         "the motion is not determined"))
    notes = [f"frame {int(frame_id[j])} has no angle: {why}" for j, why in sorted(no_angle.items())]
    if np.isfinite(ratio) and ratio > 1:
        notes.append(f"angle sigmas scaled by {ratio:.2g}, the split-half ratio of the frames' angles")
    status = refusals[0][0] if refusals else "ok"
    return Verdict(not refusals, status, [r for _, r in refusals] + notes, no_angle, figures)


def assess_points(result) -> Verdict:
    """:func:`assess` of a ``reconstruct.scan.sfm.SfmResult`` (the point-track scan). A result without
    a solution (no parallax, a failed solve) is refused with its own status and message."""
    if result.model is None:
        return Verdict(False, result.status, [result.message])
    m, p = result.model, result.params
    stated = (float(np.median(result.tracks.sigma)) if result.tracks.sigma is not None
              else float(result.options.sigma_px))
    refusal = None if result.usable else (result.status, result.message.split("; ")[0])
    turntable = m.motion == "turntable"
    sigma = None if result.sigma is None else np.asarray(
        [np.nan if v is None else v for v in result.sigma["angles_deg"]], float)
    return assess(m, p, result.rejected, stated, fitted_noise(m, p, result.rejected),
                  result.angles_deg() if turntable else None, sigma if turntable else None,
                  result.frame_ids, refusal)


def apply_to_scan(scan: dict, verdict: Verdict, frame_ids) -> dict:
    """``scan`` (scan.json's dict) with the verdict: ``usable``, ``status``, ``verdict``; the angle
    (and its sigma) of every frame without one set to None, the other angle sigmas scaled by the
    split-half ratio when it exceeds 1."""
    out = dict(scan, usable=verdict.usable, status=verdict.status,
               verdict=verdict.to_json(frame_ids))
    message = scan.get("message") or ""
    if not verdict.usable and verdict.reasons and not message.startswith(verdict.reasons[0]):
        out["message"] = "; ".join([verdict.reasons[0]] + [message] * bool(message))
    if verdict.unsupported_segments and out.get("segments") is not None:
        weak = set(verdict.unsupported_segments)
        out["segments"] = [x for x in out["segments"] if x["segment"] not in weak]
    ids = {int(frame_ids[j]) for j in verdict.no_angle}
    if out.get("angles_deg") is not None:
        out["angles_deg"] = [None if k in ids else a for k, a in enumerate(out["angles_deg"])]
    sigma = out.get("sigma")
    if isinstance(sigma, dict) and sigma.get("angles_deg") is not None:
        ratio = verdict.figures.get("split_half_ratio")
        scale = ratio if ratio is not None and np.isfinite(ratio) and ratio > 1 else 1.0
        sigma = dict(sigma, angles_deg=[None if (k in ids or s is None) else s * scale
                                        for k, s in enumerate(sigma["angles_deg"])])
        out["sigma"] = sigma
    return out


#: free motion from segments alone, started at rest (the flat start), is refused: on hand-held views
#: it ends at a wrong minimum that fits (Merton's 3 views: 46-73 % of the scene's size off, exit 0
#: before), and segments give no two-view start to begin elsewhere
FLAT_FREE_SEGMENTS = "no_start"


def assess_segments(result, stated_sigma_px: float, flat_free: bool = False) -> Verdict:
    """:func:`assess` of a ``reconstruct.scan.lines.LineResult`` (segments, with or without points), with
    the checks the point-track solve makes itself (:func:`usability`): observations
    behind the camera, and the points' median standard deviation against the structure's size
    (``uncertain``; a singular covariance is infinite); with ``flat_free`` (free motion of segments
    alone from the flat start) refused as :data:`FLAT_FREE_SEGMENTS`."""
    m, p = result.model, result.params
    rejected = np.zeros(m.n_observations, bool) if result.rejected is None else result.rejected
    noise = fitted_noise(m, p, rejected)
    refusal = None
    if flat_free:
        refusal = (FLAT_FREE_SEGMENTS, "free motion of segments alone starts at rest, which does not "
                   "reach the solution of hand-held views (Merton: 46-73 % of the size off); give "
                   "point tracks too (the two-view start) or --init quan-kanade")
    elif not result.usable:
        refusal = (result.status, result.message)
    else:
        behind = int(np.sum(~m.in_front(p)))
        X = p.points
        size = float(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))))
        point_sigma = point_sigma_median(covariance_solve(m, p, "schur"), noise)
        if behind:
            refusal = (BEHIND_CAMERA, f"{behind} observations behind the camera")
        elif not point_sigma <= UNCERTAIN_REL * size:
            refusal = (UNCERTAIN, f"uncertain: the points' standard deviation {point_sigma:.3g} is "
                                  f"over {100 * UNCERTAIN_REL:g} % of the structure's size {size:.3g}")
    angles = result.angles_deg()
    n_t = result.inputs.n_track_points
    groups = np.r_[np.arange(n_t), n_t + np.arange(m.n_points - n_t) // 2]     # a segment: one group
    verdict = assess(m, p, rejected, stated_sigma_px, noise, angles, None, result.inputs.frame_ids,
                     refusal, groups)
    weak = result.inputs.segment_ids[~segment_support(result.inputs, rejected)]
    verdict.unsupported_segments = [int(s) for s in weak]
    if weak.size:
        verdict.reasons.append(f"{weak.size} segments are not reported: fewer than "
                               f"{MIN_SEGMENT_FRAMES} frames see both their endpoints in use (a 3D "
                               "line is checked only by a third view)")
    return verdict


def segment_support(inputs, rejected: np.ndarray) -> np.ndarray:
    """``(S,)`` bool: the segment is seen, both endpoints in use, in ``MIN_SEGMENT_FRAMES`` frames.

    A 3D line has 4 degrees of freedom and each view of it gives 2 (its image line): two views
    determine it exactly, with nothing left to tell a wrong match or a rejected endpoint; a third
    view is the first check."""
    n_t, S = inputs.n_track_points, inputs.segment_ids.size
    used = inputs.is_endpoint & ~np.asarray(rejected, bool)
    seg = (inputs.ipoint - n_t) // 2
    frames = np.zeros((S, inputs.n_frames, 2), bool)
    k = np.flatnonzero(used)
    frames[seg[k], inputs.iframe[k], (inputs.ipoint[k] - n_t) % 2] = True
    return np.sum(frames.all(axis=2), axis=1) >= MIN_SEGMENT_FRAMES
