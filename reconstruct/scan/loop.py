"""Loop closure: the tracks of one physical feature, seen again after the turn, merged into one.

A tracker follows a feature until it turns out of view or is lost; when the turn passes 360 deg
(or the tracker drops a feature and finds it again) the same feature starts a new track, so the
solve gets two points for it and nothing ties the last frames to the first: the angles drift.
:func:`close_loop` takes the tracks and a first solve of them and returns merged tracks:

1. **Candidates**: pairs of reconstructed points closer than ``search_px`` image pixels (in object
   units at the object's image scale).
2. **Reprojection**: each point of a pair projected with the solve's cameras into the frames of the
   other lands on the other's observations: RMS within ``max_reprojection_px`` both ways.
3. **Appearance** (with images): the image patches of the two tracks at their observations nearest
   in turntable angle (modulo 360 deg) correlate (zero-mean NCC at least ``min_ncc``). Where those
   views are more than ``appearance_max_deg`` apart the patches look different anyway (the
   feature is foreshortened, its neighbours have moved: on the demo sphere a pair 55 deg apart
   correlated 0.56, one 135 deg apart 0.17) and the reprojection, over that much parallax, decides.
4. **Merge**: pairs, best first, join groups (union-find) as long as, in every frame two groups
   share, their observations agree within ``max_reprojection_px`` (a tracker hand-over: the
   smaller id's observation is kept there); each group takes its smallest track id.

Tracks in, tracks out: the caller solves the merged tracks again, which closes the turn.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from reconstruct.features.tracks import Tracks
from reconstruct.scan.sfm import reconstruct
from reconstruct.scan.surface import ViewCameras


@dataclass(frozen=True)
class LoopOptions:
    """Thresholds of :func:`close_loop` (pixels).

    Attributes
    ----------
    search_px : candidate pairs lie closer than this in 3D, at the object's image scale.
    max_reprojection_px : largest RMS of either point's reprojection onto the other's track.
    min_ncc : smallest patch correlation (with images).
    patch_px : half size of the square patches compared.
    appearance_max_deg : the patches are compared when the tracks' nearest views are at most this
        far apart in turntable angle (degrees).
    """

    search_px: float = 6.0
    max_reprojection_px: float = 3.0
    min_ncc: float = 0.6
    patch_px: int = 5
    appearance_max_deg: float = 30.0

    def check(self) -> None:
        if not (self.search_px > 0 and self.max_reprojection_px > 0 and -1 <= self.min_ncc <= 1
                and int(self.patch_px) == self.patch_px and self.patch_px >= 1):
            raise ValueError(f"LoopOptions needs search_px > 0, max_reprojection_px > 0, min_ncc in "
                             f"[-1, 1] and an integer patch_px >= 1, got {self}")


@dataclass(frozen=True)
class LoopClosure:
    """The outcome of :func:`close_loop`.

    Attributes
    ----------
    tracks : the tracks with every merged group under its smallest id.
    merged : (kept id, merged id) per track absorbed.
    frames_matched : frame ids of the absorbed tracks' observations (the frames tied to others).
    closing_error_deg : median over the merged pairs of the angle about the turntable axis between
        the two points of a pair in the first solve (the turn's misclosure), None without pairs.
    pairs_tested : candidate pairs examined.
    """

    tracks: Tracks
    merged: list = field(default_factory=list)
    frames_matched: list = field(default_factory=list)
    closing_error_deg: float | None = None
    pairs_tested: int = 0

    def summary(self) -> dict:
        """``scan.json``'s ``loop``."""
        return {"tracks_merged": len(self.merged), "frames_matched": len(self.frames_matched),
                "closing_error_deg": self.closing_error_deg, "pairs_tested": self.pairs_tested}


def patch(image: np.ndarray, uv, half: int) -> np.ndarray | None:
    """The ``(2 half + 1)^2`` patch around the nearest pixel of ``uv``, or None at the border."""
    c, r = int(round(uv[0])), int(round(uv[1]))
    if r - half < 0 or c - half < 0 or r + half >= image.shape[0] or c + half >= image.shape[1]:
        return None
    p = image[r - half:r + half + 1, c - half:c + half + 1]
    return p.reshape(-1, p.shape[-1] if p.ndim == 3 else 1).astype(float)


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Zero-mean normalised cross-correlation of two equal patches (0 for a flat one)."""
    a, b = a - a.mean(0), b - b.mean(0)
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    return float(np.sum(a * b) / den) if den > 0 else 0.0


class _Groups:
    """Union-find over tracks, each group keeping its observation per frame. Two groups join when
    in every frame they share their observations lie within ``max_px`` (a tracker's hand-over
    frame, where both pieces found the feature); there the group keeps its own observation."""

    def __init__(self, obs_of: dict, max_px: float):
        self.parent = {t: t for t in obs_of}
        self.obs = {t: {j: np.asarray(uv) for j, uv in o} for t, o in obs_of.items()}
        self.max_px = max_px

    def find(self, t):
        while self.parent[t] != t:
            self.parent[t] = self.parent[self.parent[t]]
            t = self.parent[t]
        return t

    def join(self, a, b) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return False
        oa, ob = self.obs[ra], self.obs[rb]
        if any(np.linalg.norm(oa[j] - ob[j]) > self.max_px for j in oa.keys() & ob.keys()):
            return False
        keep, gone = min(ra, rb), max(ra, rb)
        self.parent[gone] = keep
        self.obs[keep] = {**self.obs[gone], **self.obs[keep]}
        del self.obs[gone]
        return True


def close_loop(tracks: Tracks, cameras, frame_ids: np.ndarray, track_ids: np.ndarray,
               points_xyz: np.ndarray, angles_deg: np.ndarray, axis_point: np.ndarray,
               images=None, options: LoopOptions = LoopOptions()) -> LoopClosure:
    """Merge the tracks that follow one physical feature (module docstring).

    Parameters
    ----------
    tracks : the tracks the first solve was given (ids as in ``track_ids``).
    cameras : :class:`reconstruct.surface.ViewCameras` of the solve's frames (model frame order).
    frame_ids : (n_frames,) frame id of each model frame.
    track_ids : (n_points,) track id of each reconstructed point.
    points_xyz : (n_points, 3) the first solve's points, object frame.
    angles_deg : (n_frames,) turntable angle of each model frame (for the appearance test's
        nearest views and the closing error).
    axis_point : (3,) a point on the turntable axis (the object frame's ``z`` direction).
    images : sequence indexed by frame id of grey or colour images, or None (no appearance test).
    options : LoopOptions.
    """
    options.check()
    frame_ids, track_ids = np.asarray(frame_ids), np.asarray(track_ids)
    model_frame = {int(f): j for j, f in enumerate(frame_ids)}
    row_of = {int(t): i for i, t in enumerate(track_ids)}
    keep = np.isin(tracks.track, track_ids) & np.isin(tracks.frame, frame_ids)
    obs_of: dict = {}
    for f, t, uv in zip(tracks.frame[keep], tracks.track[keep], tracks.uv[keep]):
        obs_of.setdefault(int(t), []).append((model_frame[int(f)], uv))
    px_per_unit = float(cameras.K[0, 0] / np.median(np.linalg.norm(
        cameras.centres_in_obj() - np.median(points_xyz, axis=0), axis=1)))
    pairs = sorted(cKDTree(points_xyz).query_pairs(options.search_px / px_per_unit))

    def reprojection_rms(i_point, t_other) -> float:
        frames = np.array([j for j, _ in obs_of[t_other]])
        uv = np.array([o for _, o in obs_of[t_other]])
        pred = np.array([cameras.project(points_xyz[i_point][None], j)[0][0] for j in frames])
        return float(np.sqrt(np.mean(np.sum((pred - uv) ** 2, axis=1))))

    def looks_alike(ta, tb) -> bool:
        if images is None:
            return True
        best = min(((abs((angles_deg[ja] - angles_deg[jb] + 180) % 360 - 180), ja, ua, jb, ub)
                    for ja, ua in obs_of[ta] for jb, ub in obs_of[tb]), key=lambda x: x[0])
        gap, ja, ua, jb, ub = best
        if gap > options.appearance_max_deg:
            return True
        pa = patch(np.asarray(images[int(frame_ids[ja])]), ua, options.patch_px)
        pb = patch(np.asarray(images[int(frame_ids[jb])]), ub, options.patch_px)
        return pa is not None and pb is not None and ncc(pa, pb) >= options.min_ncc

    accepted = []
    for a, b in pairs:
        ta, tb = int(track_ids[a]), int(track_ids[b])
        err = max(reprojection_rms(a, tb), reprojection_rms(b, ta))
        if err <= options.max_reprojection_px and looks_alike(ta, tb):
            accepted.append((err, ta, tb))
    groups = _Groups(obs_of, options.max_reprojection_px)
    merged, turns = [], []
    for err, ta, tb in sorted(accepted):
        ra, rb = groups.find(ta), groups.find(tb)
        if groups.join(ta, tb):
            merged.append((min(ra, rb), max(ra, rb)))
            pa, pb = points_xyz[row_of[ta]] - axis_point, points_xyz[row_of[tb]] - axis_point
            early, late = (pa, pb) if min(j for j, _ in obs_of[ta]) < min(j for j, _ in obs_of[tb]) else (pb, pa)
            turns.append(np.degrees(np.arctan2(late[1], late[0]) - np.arctan2(early[1], early[0])))
    root = {t: groups.find(t) for t in groups.parent}
    new_track = np.array([root.get(int(t), int(t)) for t in tracks.track], np.int64)
    absorbed = {gone for _, gone in merged}
    frames_matched = sorted({int(f) for f, t in zip(tracks.frame, tracks.track) if int(t) in absorbed})
    closing = None if not turns else float(np.median((np.array(turns) + 180) % 360 - 180))
    order = np.lexsort((tracks.track, new_track, tracks.frame))   # within a frame, smaller id first
    first = np.ones(len(order), bool)
    first[1:] = (np.diff(tracks.frame[order]) != 0) | (np.diff(new_track[order]) != 0)
    rows = np.sort(order[first])               # a hand-over frame keeps one observation
    out = Tracks(tracks.frame[rows], new_track[rows], tracks.uv[rows],
                 None if tracks.sigma is None else tracks.sigma[rows])
    return LoopClosure(out, merged, frames_matched, closing, len(pairs))


def close_loop_of_result(result, images=None, options: LoopOptions = LoopOptions()) -> LoopClosure:
    """:func:`close_loop` of an :class:`~reconstruct.scan.result.ScanResult` (its tracks, cameras, points,
    angles and axis point ``c``)."""
    return close_loop(result.tracks, ViewCameras.of_result(result), result.frame_ids, result.track_ids,
                      result.points_xyz, result.angles_deg(),
                      np.asarray(result.model.value(result.params, "c"), float), images, options)


def reconstruct_closed(tracks: Tracks, camera, options, truth_points=None, images=None,
                       loop_options: LoopOptions = LoopOptions()):
    """Solve, close the loop on the solution (:func:`close_loop_of_result`) and, when tracks were
    merged, solve the merged tracks again.

    The first solve only finds the duplicates: its verdict does not stop the closure (duplicate
    tracks of a few frames each can leave points ``uncertain`` that the merged tracks pin down);
    the verdict of the last solve is the result's.

    Returns
    -------
    (result, loop) : the :class:`~reconstruct.scan.result.ScanResult` of the last solve and the
    :class:`LoopClosure` (None when the first solve has no solution).
    """
    result = reconstruct(tracks, camera, options, truth_points=truth_points)
    if result.model is None or result.params is None:
        return result, None
    loop = close_loop_of_result(result, images, loop_options)
    if not loop.merged:
        return result, loop
    return reconstruct(loop.tracks, camera, options, truth_points=truth_points), loop
