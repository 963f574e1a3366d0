"""Shared fixtures: the paper model, the per-step oracle (imported by path), small batch builders."""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from hypothesis import settings

from dcgame.controller import weight_matrices
from dcgame.engine import TrajectoryBatch
from dcgame.model import SwitchedLinearModel, paper_model
from dcgame.noise import noise_for_seeds

TESTS = Path(__file__).resolve().parent

# Property-based tests explore new examples on a developer's machine but are reproducible in CI
# (CI=true): a submission must not pass or fail by the luck of the draw.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
    settings.load_profile("ci")


def load_oracle() -> ModuleType:
    """``tests/oracle.py`` as a module, whether or not ``tests`` is a package."""
    if "dcgame_test_oracle" in sys.modules:
        return sys.modules["dcgame_test_oracle"]
    spec = importlib.util.spec_from_file_location("dcgame_test_oracle", TESTS / "oracle.py")
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    sys.modules["dcgame_test_oracle"] = module
    return module


@pytest.fixture(scope="session")
def model() -> SwitchedLinearModel:
    return paper_model()


@pytest.fixture(scope="session")
def oracle() -> ModuleType:
    return load_oracle()


def make_batch(
    model: SwitchedLinearModel,
    schedules: np.ndarray,
    seeds: list[int],
    cases: list[tuple[int, int, float, float]],
) -> TrajectoryBatch:
    """A batch from distinct schedules (S, T), seeds, and cases (schedule row, seed row, r_s, β)."""
    schedules = np.atleast_2d(np.asarray(schedules, dtype=np.int64))
    w, v = noise_for_seeds(seeds, model.W, model.V, schedules.shape[1])
    cases_arr = np.array(cases, dtype=float)
    return TrajectoryBatch(
        schedules=schedules,
        schedule_index=cases_arr[:, 0].astype(np.int64),
        w=w,
        v=v,
        noise_index=cases_arr[:, 1].astype(np.int64),
        R=weight_matrices(cases_arr[:, 2], model.n_inputs),
        beta=cases_arr[:, 3].copy(),
    )


def random_stabilisable(rng: np.random.Generator, n: int, m: int, batch: tuple[int, ...] = ()):
    """Random (A, B, Q, R): A with spectral radius up to ~1.4, B generic (controllable a.s.),
    Q = GᵀG + 0.1 I (so (A, Q) is observable), R symmetric positive definite."""
    A = rng.standard_normal((*batch, n, n))
    radius = np.max(np.abs(np.linalg.eigvals(A)), axis=-1)[..., None, None]
    A = A / radius * rng.uniform(0.3, 1.4, size=(*batch, 1, 1))
    B = rng.standard_normal((*batch, n, m))
    G = rng.standard_normal((*batch, n, n))
    Q = np.swapaxes(G, -1, -2) @ G + 0.1 * np.eye(n)
    F = rng.standard_normal((*batch, m, m))
    R = F @ np.swapaxes(F, -1, -2) + 0.5 * np.eye(m)
    return A, B, Q, R
