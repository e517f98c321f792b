"""NIST StRD nonlinear regression problems (itl.nist.gov/div898/strd) as least-squares problems.

Each file holds a model ``y = f(x; b) + e``, two starting points, certified parameters (about 11
significant digits), their standard deviations and the certified residual sum of squares. A
:class:`NISTProblem` has only globals (one block ``b1, b2, ...`` per parameter, no points or frames)
and residual ``f(x; b) - y`` with unit weight (``log y`` for Nelson, whose model is for ``log y``),
so its cost at the certified values is half the certified residual sum of squares.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reconstruct.geometry.problem import Block, Evaluation, LeastSquaresProblem, Params

DIFFICULTY = {
    "lower": ("Misra1a", "Chwirut2", "Chwirut1", "Lanczos3", "Gauss1", "Gauss2", "DanWood", "Misra1b"),
    "average": ("Kirby2", "Hahn1", "Nelson", "MGH17", "Lanczos1", "Lanczos2", "Gauss3", "Misra1c",
                "Misra1d", "Roszman1", "ENSO"),
    "higher": ("MGH09", "Thurber", "BoxBOD", "Rat42", "MGH10", "Eckerle4", "Rat43", "Bennett5"),
}


# -- the models: f(x, b) -> (values (N,), Jacobian (N, p)) ----------------------------------------------

def _exp_rise(x, b):            # Misra1a, BoxBOD: b1 (1 - exp(-b2 x))
    e = np.exp(-b[1] * x)
    return b[0] * (1 - e), np.stack([1 - e, b[0] * x * e], 1)


def _misra1b(x, b):             # b1 (1 - (1 + b2 x / 2)^-2)
    u = 1 + b[1] * x / 2
    return b[0] * (1 - u ** -2), np.stack([1 - u ** -2, b[0] * x * u ** -3], 1)


def _misra1c(x, b):             # b1 (1 - (1 + 2 b2 x)^-1/2)
    u = 1 + 2 * b[1] * x
    return b[0] * (1 - u ** -0.5), np.stack([1 - u ** -0.5, b[0] * x * u ** -1.5], 1)


def _misra1d(x, b):             # b1 b2 x / (1 + b2 x)
    u = 1 + b[1] * x
    return b[0] * b[1] * x / u, np.stack([b[1] * x / u, b[0] * x / u ** 2], 1)


def _chwirut(x, b):             # exp(-b1 x) / (b2 + b3 x)
    d = b[1] + b[2] * x
    f = np.exp(-b[0] * x) / d
    return f, np.stack([-x * f, -f / d, -x * f / d], 1)


def _lanczos(x, b):             # b1 exp(-b2 x) + b3 exp(-b4 x) + b5 exp(-b6 x)
    cols, f = [], 0
    for a, c in ((b[0], b[1]), (b[2], b[3]), (b[4], b[5])):
        e = np.exp(-c * x)
        f = f + a * e
        cols += [e, -x * a * e]
    return f, np.stack(cols, 1)


def _gauss(x, b):               # b1 exp(-b2 x) + b3 exp(-(x-b4)^2/b5^2) + b6 exp(-(x-b7)^2/b8^2)
    e = np.exp(-b[1] * x)
    f = b[0] * e
    cols = [e, -x * b[0] * e]
    for a, m, s in ((b[2], b[3], b[4]), (b[5], b[6], b[7])):
        g = np.exp(-((x - m) ** 2) / s ** 2)
        f = f + a * g
        cols += [g, a * g * 2 * (x - m) / s ** 2, a * g * 2 * (x - m) ** 2 / s ** 3]
    return f, np.stack(cols, 1)


def _danwood(x, b):             # b1 x^b2
    p = x ** b[1]
    return b[0] * p, np.stack([p, b[0] * p * np.log(x)], 1)


def _rational(n_num):           # (b1 + b2 x + ...) / (1 + b_{n+1} x + ...), numerator degree n_num - 1
    def f(x, b):
        num = sum(b[i] * x ** i for i in range(n_num))
        den = 1 + sum(b[n_num + i] * x ** (i + 1) for i in range(b.size - n_num))
        cols = [x ** i / den for i in range(n_num)]
        cols += [-num * x ** (i + 1) / den ** 2 for i in range(b.size - n_num)]
        return num / den, np.stack(cols, 1)
    return f


def _mgh17(x, b):               # b1 + b2 exp(-x b4) + b3 exp(-x b5)
    e4, e5 = np.exp(-x * b[3]), np.exp(-x * b[4])
    return (b[0] + b[1] * e4 + b[2] * e5,
            np.stack([np.ones_like(x), e4, e5, -x * b[1] * e4, -x * b[2] * e5], 1))


def _roszman1(x, b):            # b1 - b2 x - arctan(b3 / (x - b4)) / pi
    d = x - b[3]
    w = b[2] / d
    k = 1 / (np.pi * (1 + w * w))
    return (b[0] - b[1] * x - np.arctan(w) / np.pi,
            np.stack([np.ones_like(x), -x, -k / d, -k * b[2] / d ** 2], 1))


def _enso(x, b):                # b1 + b2 cos(2 pi x/12) + b3 sin(..) + b5 cos(2 pi x/b4) + ... b7
    a12 = 2 * np.pi * x / 12
    f = b[0] + b[1] * np.cos(a12) + b[2] * np.sin(a12)
    cols = [np.ones_like(x), np.cos(a12), np.sin(a12)]
    for period, c, s in ((b[3], b[4], b[5]), (b[6], b[7], b[8])):
        a = 2 * np.pi * x / period
        f = f + c * np.cos(a) + s * np.sin(a)
        cols += [(-c * np.sin(a) + s * np.cos(a)) * (-a / period), np.cos(a), np.sin(a)]
    return f, np.stack(cols, 1)


def _mgh09(x, b):               # b1 (x^2 + x b2) / (x^2 + x b3 + b4)
    n, d = x * x + x * b[1], x * x + x * b[2] + b[3]
    return b[0] * n / d, np.stack([n / d, b[0] * x / d, -b[0] * n * x / d ** 2, -b[0] * n / d ** 2], 1)


def _rat42(x, b):               # b1 / (1 + exp(b2 - b3 x))
    E = np.exp(b[1] - b[2] * x)
    u = 1 + E
    return b[0] / u, np.stack([1 / u, -b[0] * E / u ** 2, b[0] * x * E / u ** 2], 1)


def _mgh10(x, b):               # b1 exp(b2 / (x + b3))
    d = x + b[2]
    e = np.exp(b[1] / d)
    return b[0] * e, np.stack([e, b[0] * e / d, -b[0] * e * b[1] / d ** 2], 1)


def _eckerle4(x, b):            # (b1 / b2) exp(-0.5 ((x - b3) / b2)^2)
    z = (x - b[2]) / b[1]
    g = np.exp(-0.5 * z * z)
    return (b[0] / b[1] * g,
            np.stack([g / b[1], b[0] * g / b[1] ** 2 * (z * z - 1), b[0] / b[1] * g * z / b[1]], 1))


def _rat43(x, b):               # b1 / (1 + exp(b2 - b3 x))^(1/b4)
    E = np.exp(b[1] - b[2] * x)
    u = 1 + E
    p = u ** (-1 / b[3])
    dp_du = -p / (b[3] * u)
    return b[0] * p, np.stack([p, b[0] * dp_du * E, -b[0] * dp_du * E * x, b[0] * p * np.log(u) / b[3] ** 2], 1)


def _bennett5(x, b):            # b1 (b2 + x)^(-1/b3)
    v = b[1] + x
    p = v ** (-1 / b[2])
    return b[0] * p, np.stack([p, -b[0] * p / (b[2] * v), b[0] * p * np.log(v) / b[2] ** 2], 1)


def _nelson(x, b):              # log y = b1 - b2 x1 exp(-b3 x2)
    x1, x2 = x[:, 0], x[:, 1]
    e = np.exp(-b[2] * x2)
    return (b[0] - b[1] * x1 * e,
            np.stack([np.ones_like(x1), -x1 * e, b[1] * x1 * x2 * e], 1))


MODELS = {
    "Misra1a": _exp_rise, "BoxBOD": _exp_rise, "Misra1b": _misra1b, "Misra1c": _misra1c,
    "Misra1d": _misra1d, "Chwirut1": _chwirut, "Chwirut2": _chwirut, "Lanczos1": _lanczos,
    "Lanczos2": _lanczos, "Lanczos3": _lanczos, "Gauss1": _gauss, "Gauss2": _gauss, "Gauss3": _gauss,
    "DanWood": _danwood, "Kirby2": _rational(3), "Hahn1": _rational(4), "Thurber": _rational(4),
    "MGH17": _mgh17, "Roszman1": _roszman1, "ENSO": _enso, "MGH09": _mgh09, "Rat42": _rat42,
    "MGH10": _mgh10, "Eckerle4": _eckerle4, "Rat43": _rat43, "Bennett5": _bennett5, "Nelson": _nelson,
}


N_PARAMS = {"Misra1a": 2, "BoxBOD": 2, "Misra1b": 2, "Misra1c": 2, "Misra1d": 2, "DanWood": 2,
            "Chwirut1": 3, "Chwirut2": 3, "Roszman1": 4, "MGH09": 4, "Rat42": 3, "MGH10": 3,
            "Eckerle4": 3, "Rat43": 4, "Bennett5": 3, "Nelson": 3, "MGH17": 5, "Kirby2": 5,
            "Lanczos1": 6, "Lanczos2": 6, "Lanczos3": 6, "Hahn1": 7, "Thurber": 7, "Gauss1": 8,
            "Gauss2": 8, "Gauss3": 8, "ENSO": 9}


# -- files -----------------------------------------------------------------------------------------------

@dataclass
class NISTDataset:
    """One StRD file. ``x`` is ``(N,)`` (``(N, 2)`` for Nelson), ``y`` ``(N,)``; ``starts`` ``(2, p)``;
    ``certified``, ``certified_std`` ``(p,)``; ``certified_rss`` the residual sum of squares."""

    name: str
    difficulty: str
    x: np.ndarray
    y: np.ndarray
    starts: np.ndarray
    certified: np.ndarray
    certified_std: np.ndarray
    certified_rss: float


#: Corrections of the certified values in this copy of the files (Ceres' data/nist): Roszman1's b1
#: reads ``1.20196866396E-0``; NIST certifies ``2.0196866396E-01``, which reproduces the certified
#: residual sum of squares to 12 digits (tests/test_nist.py checks this).
CERTIFIED_ERRATA = {"Roszman1": {0: 2.0196866396e-01}}

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def read_nist(path) -> NISTDataset:
    """Parse a NIST StRD nonlinear regression file; ``ValueError`` names what is missing."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"cannot read NIST file {path}: {err}") from None
    name = path.stem
    if name not in MODELS:
        raise ValueError(f"{path}: unknown NIST problem {name!r}; known: {sorted(MODELS)}")
    rows = re.findall(rf"^\s*b(\d+)\s*=\s*({_NUM})\s+({_NUM})\s+({_NUM})\s+({_NUM})\s*$", text, re.M)
    if not rows or [int(r[0]) for r in rows] != list(range(1, len(rows) + 1)):
        raise ValueError(f"{path}: no table of starting and certified values 'b1 = ...'")
    table = np.array([[float(v) for v in r[1:]] for r in rows])
    rss = re.search(rf"Residual Sum of Squares:\s*({_NUM})", text)
    data = re.search(r"^Data:\s*y.*$", text, re.M)
    if rss is None or data is None:
        raise ValueError(f"{path}: missing 'Residual Sum of Squares' or the 'Data:' block")
    values = [list(map(float, line.split())) for line in text[data.end():].splitlines() if line.strip()]
    if not values or len({len(v) for v in values}) != 1:
        raise ValueError(f"{path}: the data block must be rows of equally many numbers")
    arr = np.array(values)
    difficulty = next(d for d, names in DIFFICULTY.items() if name in names)
    for i, value in CERTIFIED_ERRATA.get(name, {}).items():
        table[i, 2] = value
    return NISTDataset(name, difficulty, arr[:, 1] if arr.shape[1] == 2 else arr[:, 1:], arr[:, 0],
                       table[:, :2].T.copy(), table[:, 2].copy(), table[:, 3].copy(), float(rss.group(1)))


class NISTProblem(LeastSquaresProblem):
    """``r_k = f(x_k; b) - y_k`` (``log y_k`` for Nelson) with globals ``b1 .. bp`` only.

    Parameters
    ----------
    name : str, a key of :data:`MODELS`.
    x : (N,) or (N, 2) predictors; y : (N,) responses.
    """

    def __init__(self, name: str, x, y):
        if name not in MODELS:
            raise ValueError(f"unknown NIST model {name!r}; known: {sorted(MODELS)}")
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if y.ndim != 1 or x.shape[0] != y.shape[0]:
            raise ValueError(f"y must have shape (N,) and x (N,) or (N, 2) with the same N, got "
                             f"{y.shape} and {x.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("x and y (the observations) must be finite")
        if name == "Nelson" and np.any(y <= 0):
            raise ValueError("Nelson's model is for log y: y must be > 0")
        self.name, self.x, self.y = name, x, y
        self.target = np.log(y) if name == "Nelson" else y
        n_params = N_PARAMS[name]
        n = y.shape[0]
        super().__init__(residual_dim=1, point_blocks=(), frame_blocks=(),
                         global_blocks=tuple(Block(f"b{i + 1}", 1) for i in range(n_params)),
                         n_points=0, n_frames=0, ipoint=np.zeros(n, np.int64), iframe=np.zeros(n, np.int64))

    @classmethod
    def from_dataset(cls, data: NISTDataset) -> "NISTProblem":
        return cls(data.name, data.x, data.y)

    def params(self, b) -> Params:
        """Params holding ``b`` ``(p,)``."""
        return Params(np.zeros((0, 0)), np.zeros((0, 0)), np.array(b, dtype=float))

    def subset(self, index) -> "NISTProblem":
        """The same model on observations ``index``."""
        return NISTProblem(self.name, self.x[index], self.y[index])

    def evaluate(self, params: Params, jacobians: bool = True) -> Evaluation:
        with np.errstate(all="ignore"):      # a wild trial step may overflow; the solvers reject it
            f, J = MODELS[self.name](self.x, params.globals_)
        return Evaluation((f - self.target)[:, None], None, None, J[:, None, :] if jacobians else None)
