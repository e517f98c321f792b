"""Per-iteration history shared by both solvers."""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from reconstruct.geometry.problem import Params


def rms(residuals: np.ndarray, used: np.ndarray) -> float:
    """``sqrt(sum_used |r_k|^2 / N_used)``: RMS over the used observations of the whitened residual
    norm (pixels when the whitening is the identity)."""
    r = residuals[used]
    return float(np.sqrt(np.einsum("nk,nk->", r, r) / max(r.shape[0], 1)))


class Recorder:
    """Collects history entries over all robust rounds and drives the optional progress bar.

    ``iteration`` in an entry counts LM iterations over all rounds; iteration 0 of every round is its
    starting point (not counted as an iteration).
    """

    def __init__(self, metrics: dict, progress: bool, total: int):
        self.metrics = metrics
        self.history: list[dict] = []
        self.round = 0
        self.used = None
        self.offset = 0          # iterations done in earlier rounds
        self.stats: dict[str, int] = {}   # solver counters (ceres: cache hits, misses, passes, calls)
        self.bar = tqdm(total=total, disable=None if progress else True, desc="LM", unit="it",
                        leave=False)  # None: a bar on a terminal only, never into a log

    def start_round(self, round_index: int, used: np.ndarray) -> None:
        if self.history:
            self.offset = self.history[-1]["iteration"]
        self.round, self.used = round_index, used

    @property
    def iterations(self) -> int:
        return self.history[-1]["iteration"] if self.history else 0

    def record(self, *, iteration: int, x: Params, residuals: np.ndarray, cost: float, mu: float,
               step_norm: float, accepted: bool) -> None:
        entry = {"iteration": self.offset + iteration, "round": self.round, "cost": float(cost),
                 "rms_px": rms(residuals, self.used), "mu": float(mu), "step_norm": float(step_norm),
                 "accepted": bool(accepted)}
        for name, fn in self.metrics.items():
            entry[name] = float(fn(x))
        self.history.append(entry)
        if iteration:
            self.bar.update(1)
        self.bar.set_postfix(cost=f"{cost:.6g}", round=self.round)

    def close(self) -> None:
        self.bar.close()
