"""The observations of one scan problem: point tracks and line-segment endpoints as flat arrays
(:class:`ProblemInputs`), each endpoint whitened by eq. 13-14."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reconstruct.features.tracks import Segments, Tracks
from reconstruct.geometry.model import TurntableModel, sqrt_info_line_endpoint


#: ``c∥ / c⊥`` of an endpoint observation: the paper requires ``< 0.005``; 0.001 keeps the slide of
#: an endpoint along its line 1000x cheaper than a move across it while still anchoring it weakly.
C_PAR_RATIO = 1e-3


MAX_C_PAR_RATIO = 0.005


@dataclass(frozen=True)
class ProblemInputs:
    """Point tracks and segment endpoints as the flat observations of one problem.

    Points ``0..n_track_points-1`` are the tracks (in increasing track id), then two points per
    segment (``n_track_points + 2 s`` and ``+ 1`` for the ``s``-th segment id, endpoint ``uv1`` then
    ``uv2``).

    Attributes
    ----------
    ipoint, iframe : (N,) int64 model indices.
    uv : (N, 2) observed pixels (an endpoint observation is the observed endpoint).
    sqrt_info : (N, 2, 2) whitening ``W`` (``I / sigma`` for points, eq. 13-14 for endpoints).
    is_endpoint : (N,) bool, the observation is a segment endpoint.
    normal_uv : (N, 2) unit normal of the observed line (zeros for point observations).
    frame_ids : (F,) the frame id of each model frame.
    track_ids : (n_track_points,) the track id of each track point.
    segment_ids : (S,) the segment id of each segment.
    c_par_ratio : float, ``c∥ / c⊥``.
    """

    ipoint: np.ndarray
    iframe: np.ndarray
    uv: np.ndarray
    sqrt_info: np.ndarray
    is_endpoint: np.ndarray
    normal_uv: np.ndarray
    frame_ids: np.ndarray
    track_ids: np.ndarray
    segment_ids: np.ndarray
    c_par_ratio: float

    @property
    def n_frames(self) -> int:
        return int(self.frame_ids.size)

    @property
    def n_track_points(self) -> int:
        return int(self.track_ids.size)

    @property
    def n_points(self) -> int:
        return self.n_track_points + 2 * int(self.segment_ids.size)

    def endpoint_index(self) -> np.ndarray:
        """``(S, 2)`` model point index of both endpoints of every segment."""
        return self.n_track_points + np.arange(2 * self.segment_ids.size).reshape(-1, 2)


def _ids_with_two(ids: np.ndarray) -> np.ndarray:
    u, counts = np.unique(ids, return_counts=True)
    return u[counts >= 2]


def segment_problem_inputs(segments: Segments | None = None, tracks: Tracks | None = None,
                           sigma_px: float = 1.0, c_par_ratio: float = C_PAR_RATIO) -> ProblemInputs:
    """Observations of segments and (optionally) point tracks for one problem.

    Parameters
    ----------
    segments : Segments or None, ``uv1`` always observes the segment's first endpoint.
    tracks : Tracks or None; their ``sigma`` is used where given.
    sigma_px : float, standard deviation (pixels) of a point coordinate and of an endpoint across
        its line, where the tracks carry none.
    c_par_ratio : float in ``[0, 0.005)``, ``c∥ / c⊥`` for endpoints.

    Returns
    -------
    ProblemInputs
        Segments and tracks seen in fewer than two frames are left out.
    """
    if segments is None and tracks is None:
        raise ValueError("give segments, tracks or both")
    if segments is not None and not isinstance(segments, Segments):
        raise ValueError(f"segments must be reconstruct.features.tracks.Segments, got {type(segments).__name__}")
    if tracks is not None and not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be reconstruct.features.tracks.Tracks, got {type(tracks).__name__}")
    if not (np.isfinite(sigma_px) and sigma_px > 0):
        raise ValueError(f"sigma_px must be a finite number > 0, got {sigma_px!r}")
    if not (0 <= c_par_ratio < MAX_C_PAR_RATIO):
        raise ValueError(f"c_par_ratio must lie in [0, {MAX_C_PAR_RATIO}) (the paper's c_par < 0.005 "
                         f"c_perp), got {c_par_ratio!r}")
    tracks = Tracks.empty() if tracks is None else tracks
    segments = (Segments(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)))
                if segments is None else segments)
    length = np.linalg.norm(segments.uv2 - segments.uv1, axis=1)
    if np.any(length == 0):
        k = int(np.flatnonzero(length == 0)[0])
        raise ValueError(f"segment {segments.segment[k]} in frame {segments.frame[k]} has zero "
                         "length: its direction (and so its normal) is undefined")
    track_ids = _ids_with_two(tracks.track)
    segment_ids = _ids_with_two(segments.segment)
    t_rows = np.flatnonzero(np.isin(tracks.track, track_ids))
    s_rows = np.flatnonzero(np.isin(segments.segment, segment_ids))
    if t_rows.size + s_rows.size == 0:
        raise ValueError("no track or segment is seen in two or more frames")
    frame_ids = np.unique(np.r_[tracks.frame[t_rows], segments.frame[s_rows]])
    n_t = track_ids.size

    t_sigma = np.full(t_rows.size, float(sigma_px)) if tracks.sigma is None else tracks.sigma[t_rows]
    s_seg = np.searchsorted(segment_ids, segments.segment[s_rows])
    direction = segments.uv2[s_rows] - segments.uv1[s_rows]
    W_end = sqrt_info_line_endpoint(direction, sigma_px ** -2, c_par_ratio * sigma_px ** -2)
    d = direction / np.linalg.norm(direction, axis=1)[:, None]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)

    ipoint = np.r_[np.searchsorted(track_ids, tracks.track[t_rows]), n_t + 2 * s_seg, n_t + 2 * s_seg + 1]
    iframe = np.searchsorted(frame_ids, np.r_[tracks.frame[t_rows], segments.frame[s_rows],
                                              segments.frame[s_rows]])
    uv = np.vstack([tracks.uv[t_rows], segments.uv1[s_rows], segments.uv2[s_rows]])
    W = np.concatenate([np.eye(2)[None] / t_sigma[:, None, None], W_end, W_end])
    is_end = np.r_[np.zeros(t_rows.size, bool), np.ones(2 * s_rows.size, bool)]
    normal_uv = np.vstack([np.zeros((t_rows.size, 2)), normal, normal])
    return ProblemInputs(ipoint.astype(np.int64), iframe.astype(np.int64), uv, W, is_end, normal_uv,
                         frame_ids, track_ids, segment_ids, float(c_par_ratio))


def segments_from_point_pairs(tracks: Tracks) -> Segments:
    """The paper's section 8.3 test: successive points ``2s, 2s+1`` joined into segment ``s``,
    observed in the frames where both are seen."""
    if not isinstance(tracks, Tracks):
        raise ValueError(f"tracks must be reconstruct.features.tracks.Tracks, got {type(tracks).__name__}")
    key = {(int(f), int(t)): k for k, (f, t) in enumerate(zip(tracks.frame, tracks.track))}
    rows = [(f, t // 2, k, key[(f, t + 1)]) for (f, t), k in key.items()
            if t % 2 == 0 and (f, t + 1) in key]
    rows.sort()
    if not rows:
        raise ValueError("no frame sees both points of any pair (2s, 2s+1)")
    f, s, a, b = (np.array(c) for c in zip(*rows))
    return Segments(f, s, tracks.uv[a], tracks.uv[b])


def build_model(inputs: ProblemInputs, motion: str = "turntable", projection: str = "p2") -> TurntableModel:
    """The :class:`TurntableModel` over every observation of ``inputs`` (all blocks at defaults)."""
    return TurntableModel(inputs.ipoint, inputs.iframe, inputs.uv, n_points=inputs.n_points,
                          n_frames=inputs.n_frames, motion=motion, projection=projection,
                          sqrt_info=inputs.sqrt_info)


def perpendicular_px(inputs: ProblemInputs, predicted_uv: np.ndarray) -> np.ndarray:
    """Signed image distance (pixels) of each predicted endpoint from its observed line, ``(n_end,)``
    over the endpoint observations (``inputs.is_endpoint``) in order.

    The observed endpoint lies on the observed line, so the distance is ``n · (u_pred - uv)``.
    """
    predicted_uv = np.asarray(predicted_uv, float)
    if predicted_uv.shape != inputs.uv.shape:
        raise ValueError(f"predicted_uv must have shape {inputs.uv.shape}, got {predicted_uv.shape}")
    e = inputs.is_endpoint
    return np.einsum("nk,nk->n", inputs.normal_uv[e], predicted_uv[e] - inputs.uv[e])
