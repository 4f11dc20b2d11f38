"""Per-participant parameters of the human model, drawn from a seed.

The ranges are chosen so that simulated dyads land near the paper's blind human-human
statistics (Table avg_std); the preferred steady lateral speed is centred on the 0.35 m/s of
section "Lateral and Rotation Movement Characteristics" (Fig. cvel).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from control.validate import choice, in_range, non_negative, positive


@dataclass(frozen=True)
class ParticipantParams:
    """One simulated person. Units are in the names; both roles use the same person model."""

    hand_stiffness_npm: float = 260.0
    hand_damping_nspm: float = 45.0
    vertical_stiffness_npm: float = 900.0
    vertical_damping_nspm: float = 60.0
    reaction_delay_s: float = 0.20
    start_delay_s: float = 0.5
    preferred_speed_mps: float = 0.35
    preferred_angular_speed_radps: float = 0.40
    cue_strength: float = 1.0
    force_noise_n: float = 0.8
    handedness: str = "right"
    # Follower side: how the person reads the torque cues (Algorithm-1-like triggers).
    trigger_tz_nm: float = 3.0
    trigger_tx_nm: float = 1.5
    decision_time_s: float = 0.15
    lateral_yield_nspm: float = 45.0
    hold_yield_nspm: float = 220.0
    anterior_yield_nspm: float = 60.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if name == "handedness":
                choice("handedness", value, ("right", "left"))
            elif name in ("reaction_delay_s", "start_delay_s", "force_noise_n"):
                non_negative(name, value)
            else:
                positive(name, value)
        in_range("reaction_delay_s", self.reaction_delay_s, 0.0, 2.0)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> ParticipantParams:
        """Draw a participant; 10% are left-handed (the paper's HHI cohort: 4 of 42)."""

        def u(lo: float, hi: float) -> float:
            return float(rng.uniform(lo, hi))

        return cls(
            hand_stiffness_npm=u(200.0, 340.0),
            hand_damping_nspm=u(35.0, 60.0),
            vertical_stiffness_npm=u(700.0, 1100.0),
            vertical_damping_nspm=u(45.0, 75.0),
            reaction_delay_s=u(0.15, 0.30),
            start_delay_s=u(0.3, 0.9),
            preferred_speed_mps=float(np.clip(rng.normal(0.35, 0.05), 0.2, 0.5)),
            preferred_angular_speed_radps=float(np.clip(rng.normal(0.40, 0.06), 0.25, 0.6)),
            cue_strength=u(0.8, 1.5),
            force_noise_n=u(0.4, 1.2),
            handedness="left" if rng.uniform() < 0.1 else "right",
            trigger_tz_nm=u(2.2, 3.8),
            trigger_tx_nm=u(1.0, 2.0),
            decision_time_s=u(0.10, 0.30),
            lateral_yield_nspm=u(35.0, 60.0),
            hold_yield_nspm=u(160.0, 300.0),
            anterior_yield_nspm=u(45.0, 80.0),
        )

    @classmethod
    def from_seed(cls, seed: int) -> ParticipantParams:
        return cls.sample(np.random.default_rng(seed))
