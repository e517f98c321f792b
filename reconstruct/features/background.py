"""Still background tracks: features that do not turn with the table (a table edge, cloth folds,
a cable), recognised from the tracks alone and dropped before a turntable solve.

The rule (:func:`still_track_ids`), with ``T = k_noise * noise_px`` the stillness threshold:

1. **The track stays put**: at least 90 % of its observations lie within ``T`` of the track's
   median image position (90 %, not all, so that one gross outlier does not make a still track
   look moving). With Gaussian noise of ``noise_px`` per coordinate an observation leaves a radius
   of ``5 sigma`` with probability ``exp(-12.5) = 4e-6``, so a still track passes at ``k_noise = 5``.
2. **Over enough turn**: a point of the object at image distance ``rho`` from the image of the
   rotation axis moves along an ellipse of size ``rho``; a point on the axis does not move at all
   and looks exactly like background. So a track is called still only if, over its own span of
   frames, the *moving* tracks of the sequence (those failing test 1) travel far: the sum over
   the span's frame steps of the median per-frame image displacement of the moving tracks is at
   least ``min_travel * T`` (default 16 T). A typical object point then moves well beyond ``T``
   while this track did not; a short track, or one in a part of the sequence where nothing moves,
   is kept. The travel asked is large because a point also barely moves in the image while it
   passes the silhouette, where it turns along the line of sight (over a turn ``d`` its image
   leaves the line only by about ``rho d^2 / 8``): with ``4 T`` the Oxford dinosaur's 3-frame limb
   tracks were dropped by the dozen (127 of 4983 at 1 px), with ``16 T`` one. What is still
   dropped of the object: points whose image stays within ``T`` of one place while the typical
   point travels ``16 T``, i.e. points very near the axis' image; they see the turn with almost
   no parallax, so the solve loses little with them.
3. Tracks of fewer than 3 observations are never flagged (too short to tell).
"""

from __future__ import annotations

import numpy as np

from reconstruct.features.tracks import Tracks

#: Share of a still track's observations that must lie within the threshold of its median.
STILL_SHARE = 0.9


def _per_track(tracks: Tracks):
    """Rows sorted by ``(track, frame)``: ``order``, track ids ``(n,)``, and start offsets
    ``(n + 1,)`` of each track's rows in ``order``."""
    order = np.lexsort((tracks.frame, tracks.track))
    ids, starts = np.unique(tracks.track[order], return_index=True)
    return order, ids, np.append(starts, len(order))


def track_extent_px(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Per track: its id ``(n,)`` and the 90th percentile ``(n,)`` of the distances (pixels) of
    its observations from its median image position."""
    order, ids, bounds = _per_track(tracks)
    uv = tracks.uv[order]
    extent = np.empty(len(ids))
    for k in range(len(ids)):
        p = uv[bounds[k]:bounds[k + 1]]
        extent[k] = np.quantile(np.linalg.norm(p - np.median(p, axis=0), axis=1), STILL_SHARE)
    return ids, extent


def sequence_speed_px(tracks: Tracks, moving_ids: np.ndarray) -> np.ndarray:
    """Median image displacement per frame step of the ``moving_ids`` tracks, pixels ``(F,)``
    with ``F = max frame + 1``: entry ``f`` is the step from frame ``f`` to ``f + 1`` (0 where no
    moving track spans it). A track missing frames between two observations contributes its
    displacement divided by the gap to every step of the gap."""
    F = int(tracks.frame.max()) + 1
    sel = np.isin(tracks.track, moving_ids)
    order = np.lexsort((tracks.frame[sel], tracks.track[sel]))
    fr, tr, uv = tracks.frame[sel][order], tracks.track[sel][order], tracks.uv[sel][order]
    same = tr[1:] == tr[:-1]
    f0, gap = fr[:-1][same], (fr[1:] - fr[:-1])[same]
    speed = np.linalg.norm(uv[1:] - uv[:-1], axis=1)[same] / gap
    offset = np.arange(int(gap.sum())) - np.repeat(np.cumsum(gap) - gap, gap)
    steps, values = np.repeat(f0, gap) + offset, np.repeat(speed, gap)
    out = np.zeros(F)
    by = np.argsort(steps, kind="stable")
    steps, values = steps[by], values[by]
    cut = np.flatnonzero(np.diff(steps)) + 1
    for s, v in zip(np.split(steps, cut), np.split(values, cut)):
        if len(s):
            out[s[0]] = np.median(v)
    return out


def still_track_ids(tracks: Tracks, noise_px: float, k_noise: float = 5.0,
                    min_travel: float = 16.0) -> np.ndarray:
    """Ids of the tracks that do not turn with the table (the rule in the module docstring).

    Parameters
    ----------
    tracks : the point tracks (pixels).
    noise_px : the tracker's noise, standard deviation per coordinate, pixels (> 0).
    k_noise : the stillness threshold ``T = k_noise * noise_px``.
    min_travel : how far, in units of ``T``, the sequence's moving tracks must travel over a
        track's span for it to be called still.

    Returns
    -------
    (m,) int64 sorted track ids.
    """
    if not (np.isfinite(noise_px) and noise_px > 0):
        raise ValueError(f"noise_px must be a finite number > 0, got {noise_px}")
    if len(tracks) == 0:
        return np.zeros(0, np.int64)
    T = k_noise * noise_px
    ids, extent = track_extent_px(tracks)
    speed = sequence_speed_px(tracks, ids[extent > T])
    travel = np.concatenate([[0.0], np.cumsum(speed)])     # travel[f] = steps 0 .. f-1
    order, ids2, bounds = _per_track(tracks)
    fr = tracks.frame[order]
    first, last = fr[bounds[:-1]], fr[bounds[1:] - 1]
    n_obs = np.diff(bounds)
    span_travel = travel[last] - travel[first]
    still = (extent <= T) & (span_travel >= min_travel * T) & (n_obs >= 3)
    return ids[still].astype(np.int64)


def drop_tracks(tracks: Tracks, ids: np.ndarray) -> Tracks:
    """``tracks`` without the rows of the track ids ``ids``."""
    keep = ~np.isin(tracks.track, ids)
    return Tracks(tracks.frame[keep], tracks.track[keep], tracks.uv[keep],
                  None if tracks.sigma is None else tracks.sigma[keep])
