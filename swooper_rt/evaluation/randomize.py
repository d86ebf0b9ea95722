"""Seeded domain randomisation of a scenario, applied as twin perturbations.

Per trial the twin's drone differs from the nominal one as the real drone may:
mass, thrust gain (propellers, battery), command latency (radio, MSP, scheduler),
mocap noise and delay. The draws multiply the scenario's own ``mass_factor`` and
``thrust_gain_factor``; latency and noise replace the scenario's values only where
it left them ``null`` (a scenario that fixes them is taken at its word).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from swooper_rt.hil.scenario import Perturbations, Scenario


@dataclass(frozen=True)
class Randomization:
    """Ranges of the uniform draws (the brief's and the paper's training ranges)."""

    mass_frac: float = 0.20
    """Mass factor drawn from 1 +- this."""
    thrust_gain_frac: float = 0.15
    """Thrust-gain factor drawn from 1 +- this."""
    command_latency_s: tuple[float, float] = (0.0, 0.040)
    mocap_noise_m: tuple[float, float] = (0.0002, 0.002)
    mocap_latency_s: tuple[float, float] = (0.002, 0.015)


NOMINAL_RANGES = Randomization()


def draw_perturbations(
    base: Perturbations, rng: np.random.Generator, r: Randomization = NOMINAL_RANGES
) -> Perturbations:
    """A randomised copy of ``base`` (see module docstring for the rules)."""
    mass = float(base.mass_factor * rng.uniform(1.0 - r.mass_frac, 1.0 + r.mass_frac))
    gain = float(
        base.thrust_gain_factor * rng.uniform(1.0 - r.thrust_gain_frac, 1.0 + r.thrust_gain_frac)
    )
    latency = float(rng.uniform(*r.command_latency_s))
    noise = float(rng.uniform(*r.mocap_noise_m))
    mocap_latency = float(rng.uniform(*r.mocap_latency_s))
    return dataclasses.replace(
        base,
        mass_factor=float(np.clip(mass, 0.5, 2.0)),
        thrust_gain_factor=float(np.clip(gain, 0.5, 1.5)),
        command_latency_s=latency if base.command_latency_s is None else base.command_latency_s,
        mocap_noise_m=noise if base.mocap_noise_m is None else base.mocap_noise_m,
        mocap_latency_s=mocap_latency if base.mocap_latency_s is None else base.mocap_latency_s,
    )


def randomized_scenario(
    scenario: Scenario, rng: np.random.Generator, r: Randomization = NOMINAL_RANGES
) -> Scenario:
    """The scenario with randomised perturbations (everything else unchanged)."""
    pert = draw_perturbations(scenario.spec.perturbations, rng, r)
    spec = dataclasses.replace(scenario.spec, perturbations=pert)
    return dataclasses.replace(scenario, spec=spec)


def trial_seeds(seed: int, scenario_index: int, trial: int) -> tuple[int, np.random.Generator]:
    """(twin seed, randomisation generator) of one trial; independent per (seed, scenario,
    trial)."""
    ss = np.random.SeedSequence([seed, scenario_index, trial])
    twin_ss, rand_ss = ss.spawn(2)
    return int(twin_ss.generate_state(1)[0]), np.random.default_rng(rand_ss)
