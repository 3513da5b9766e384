"""A seeded sampler whose draws depend on (seed, trial number), not on the process's history.

A seeded Optuna sampler keeps one RNG stream per object. Every restarted or cooperating sweep
process builds its own sampler with the same seed, so each one replays the stream from its
start: the first random draw of every process is the same point. :class:`TrialSeededSampler`
reseeds the wrapped sampler's RNGs from ``(seed, trial.number)`` before each trial, so a
study's trials are distinct draws whatever the number of processes and restarts, and a
second study with the same seed draws the same point for the same trial number (given the
same finished trials before it, for model-based samplers such as TPE).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from optuna.distributions import BaseDistribution
from optuna.samplers import BaseSampler
from optuna.samplers._lazy_random_state import LazyRandomState
from optuna.study import Study
from optuna.trial import FrozenTrial, TrialState


def trial_seed(seed: int, number: int) -> int:
    """The RNG seed of trial ``number`` of a study sampled with ``seed`` (a uint32)."""
    return int(np.random.SeedSequence([int(seed), int(number)]).generate_state(1)[0])


def reseed_sampler(sampler: BaseSampler, seed: int) -> int:
    """Seed in place every RNG of ``sampler`` and of the samplers it holds.

    Optuna samplers keep their streams as ``LazyRandomState`` or ``np.random.RandomState``
    attributes (TPE: ``_rng`` and ``_random_sampler._rng``; CmaEs: ``_cma_rng`` and
    ``_independent_sampler``); objects that share one of them (NSGA-II's crossover strategy)
    see the new state because it is seeded in place.

    Returns:
        How many RNGs were seeded (0: the sampler has none this function knows).
    """
    seen: set[int] = set()

    def walk(obj: Any) -> int:
        if id(obj) in seen:
            return 0
        seen.add(id(obj))
        n = 0
        for value in vars(obj).values():
            if isinstance(value, LazyRandomState):
                value.rng.seed(seed)
                n += 1
            elif isinstance(value, np.random.RandomState):
                value.seed(seed)
                n += 1
            elif isinstance(value, BaseSampler):
                n += walk(value)
        return n

    return walk(sampler)


class TrialSeededSampler(BaseSampler):
    """Wraps a sampler and reseeds it from ``(seed, trial.number)`` before each trial.

    Args:
        sampler: The sampler that draws (built with any seed; its RNGs are reseeded).
        seed: The study's seed (``hydra.sweeper.sampler.seed``).

    Raises:
        ValueError: If ``sampler`` has no RNG that can be reseeded (its draws would repeat
            across processes).
    """

    def __init__(self, sampler: BaseSampler, seed: int) -> None:
        self.sampler = sampler
        self.seed = int(seed)
        if reseed_sampler(sampler, self.seed) == 0:
            raise ValueError(
                f"hydra.sweeper.sampler: {type(sampler).__name__} has no RNG attribute to reseed "
                f"per trial, but got seed={self.seed}; set seed: null for this sampler."
            )

    def __repr__(self) -> str:
        return f"TrialSeededSampler({self.sampler!r}, seed={self.seed})"

    def infer_relative_search_space(
        self, study: Study, trial: FrozenTrial
    ) -> dict[str, BaseDistribution]:
        return self.sampler.infer_relative_search_space(study, trial)

    def sample_relative(
        self, study: Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        return self.sampler.sample_relative(study, trial, search_space)

    def sample_independent(
        self,
        study: Study,
        trial: FrozenTrial,
        param_name: str,
        param_distribution: BaseDistribution,
    ) -> Any:
        return self.sampler.sample_independent(study, trial, param_name, param_distribution)

    def before_trial(self, study: Study, trial: FrozenTrial) -> None:
        # Called by optuna.Trial() once the storage gave the trial its number, before any draw.
        reseed_sampler(self.sampler, trial_seed(self.seed, trial.number))
        self.sampler.before_trial(study, trial)

    def after_trial(
        self,
        study: Study,
        trial: FrozenTrial,
        state: TrialState,
        values: Sequence[float] | None,
    ) -> None:
        self.sampler.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self.sampler.reseed_rng()


def seeded_per_trial(sampler: BaseSampler, seed: Any) -> BaseSampler:
    """``sampler`` wrapped in :class:`TrialSeededSampler` when ``seed`` is set, else as is.

    An unseeded sampler draws from OS entropy in every process: distinct, not reproducible.
    """
    if seed is None:
        return sampler
    return TrialSeededSampler(sampler, int(seed))
