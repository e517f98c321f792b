"""bench/robustness.py loaded as a module (bench/ is scripts, not a package): its scene draws, runs
and the Cramér-Rao yardstick of the sphere test are shared by the tests and the benches."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


robustness = _load("robustness")
