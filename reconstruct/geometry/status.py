"""The one status vocabulary of the engine, the calibration, the scan, the initialisers and the trackers.

A status is a plain string (so it is what scan.json, calib.json and the reports print), named here once;
code compares against these names, never against a literal or a message. A result that is not usable
is falsy (:class:`Outcome`) and its ``message`` says why.

==================  =========================================================================
engine (solve)      ``converged``, ``max_iterations`` (both usable, as Ceres' ``IsSolutionUsable``),
                    ``failed``, ``degenerate``
scan                ``ok``; refused: ``no_parallax``, ``behind_camera``, ``ambiguous``, ``uncertain``
calibration         an engine status, ``too_few_frames``, ``mirrored``
initialisers        ``ok``, ``incomplete`` (the features cannot take the method), a method's own
trackers            ``ok``, ``too_few_frames``, ``no_features``, ``no_tracks``
==================  =========================================================================
"""

from __future__ import annotations

OK = "ok"

# -- the engine
CONVERGED = "converged"
MAX_ITERATIONS = "max_iterations"
FAILED = "failed"
DEGENERATE = "degenerate"
#: engine statuses whose parameters are usable (Ceres' ``IsSolutionUsable``: converged or stopped early)
USABLE = (CONVERGED, MAX_ITERATIONS)

# -- why a converged scan is refused (reconstruct.scan.verdict)
NO_PARALLAX = "no_parallax"
BEHIND_CAMERA = "behind_camera"
AMBIGUOUS = "ambiguous"
UNCERTAIN = "uncertain"

# -- inputs that cannot give a result
TOO_FEW_FRAMES = "too_few_frames"
INCOMPLETE = "incomplete"
NO_FEATURES = "no_features"
NO_TRACKS = "no_tracks"
MIRRORED = "mirrored"


class Outcome:
    """Mixin of a result with a ``usable`` attribute or property: the result is truthy exactly when it
    is usable (scikit-image's ``FailedEstimation`` idea), so ``if not result: ... result.message``."""

    def __bool__(self) -> bool:
        return bool(self.usable)
