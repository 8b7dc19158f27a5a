"""How a reset draws the wheels' speeds, shared by every engine's reset.

Each wheel on its own (``episode.initial.wheel_speed_fraction``, uniform per wheel) rarely puts
*every* wheel high at once: with three wheels each uniform in +-90 %, all three past 85 % is one
start in ~700. The validate stage asks for exactly that corner: its ``wheel_saturation`` feature
sets every wheel's ``|speed fraction|`` to one value, each wheel keeping a sign
(:mod:`pipeline.validation.sampling`). So with probability ``episode.initial.wheels_together`` a
reset draws those inputs instead: one saturation ``s`` uniform in
``wheels_together_saturation`` for every wheel, each with a random sign.

A wheel set with a null space (more wheels than axes) starts at its minimum-norm split, as
null-motion control leaves it (:mod:`twin.physics.wheels`); the corner then draws its signs among
the patterns that split keeps (every wheel at ``s`` holding only momentum the body can dump),
and when no pattern is kept (a skewed set) takes the split of a random pattern scaled so that its
largest wheel is at ``s``.

The draw is made from the copy's own generator, and the ``wheels_together`` coin is tossed only
when that probability is above zero, so a mission without it draws what it drew before.
"""

from __future__ import annotations

import itertools

import numpy as np

from twin.physics.wheels import minimum_norm_speeds

#: Relative size of a pattern's null-space part below which the minimum-norm split keeps it.
_KEPT = 1e-9


class WheelStarts:
    """The wheel-speed draw of one engine's resets.

    Args:
        init: The mission's ``episode.initial`` (:class:`schemas.episode.InitialConditions`).
        max_speed: [rad/s] Each wheel's speed limit, shape (W,).
        wheel_matrix: ``G`` (3, W), each wheel's axis times its spin inertia.
        wheel_pinv: ``G^+`` (W, 3).
        null_space: Whether the set has a null space (starts go to the minimum-norm split).
    """

    def __init__(self, init, max_speed: np.ndarray, wheel_matrix: np.ndarray,
                 wheel_pinv: np.ndarray, null_space: bool):
        self.init = init
        self.max_speed = np.asarray(max_speed, dtype=float)
        self.G, self.pinv, self.null_space = wheel_matrix, wheel_pinv, null_space
        w = len(self.max_speed)
        patterns = np.array(list(itertools.product((1.0, -1.0), repeat=w)))
        if null_space:
            speeds = patterns * self.max_speed
            split = minimum_norm_speeds(speeds, self.G, self.pinv)
            off = np.linalg.norm(split - speeds, axis=1) / np.linalg.norm(speeds, axis=1)
            kept = patterns[off < _KEPT]
            #: The sign patterns the corner draws from; ``exact``: each keeps every wheel at s.
            self.patterns, self.exact = (kept, True) if len(kept) else (patterns, False)
        else:
            self.patterns, self.exact = patterns, True

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """[rad/s] One reset's wheel speeds, shape (W,)."""
        init = self.init
        if init.wheels_together > 0.0 and rng.random() < init.wheels_together:
            span = init.wheels_together_saturation
            s = rng.uniform(span.low, span.high)
            signs = self.patterns[rng.integers(len(self.patterns))]
            speeds = s * signs * self.max_speed
            if self.exact:
                return speeds
            split = minimum_norm_speeds(speeds, self.G, self.pinv)
            largest = float(np.max(np.abs(split) / self.max_speed))
            return split * (s / largest) if largest > 0 else split
        frac = rng.uniform(init.wheel_speed_fraction.low, init.wheel_speed_fraction.high,
                           len(self.max_speed))
        speeds = frac * self.max_speed
        if self.null_space:
            speeds = minimum_norm_speeds(speeds, self.G, self.pinv)
        return speeds


__all__ = ["WheelStarts"]
