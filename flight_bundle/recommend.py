"""The recommendation engine: observation -> action, probabilities, instructions, authority.

Every cycle yields one decision record (the downlink encoder's input, keys fixed):

``{"time_s", "cycle", "action", "action_index", "probs", "authority", "approval",
"observation", "telemetry", "problems"}``

``authority`` is the chosen action's level: ``recommend`` (a human approves, ``approval`` is
``"pending"``) or ``autonomous`` (the runtime also emits a command record, ``approval`` is
``"autonomous"``). When the telemetry cannot be translated there is no recommendation:
``action``, ``action_index`` and ``authority`` are None, ``approval`` is ``"none"``, and
``problems`` says why.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypedDict

import numpy as np

from flight_bundle.inference import NumpyPolicy
from flight_bundle.translator import Translation
from schemas.bundle import AuthoritySettings
from schemas.specs import ObservationSpec


class DecisionRecord(TypedDict):
    """One cycle's decision (the keys are :data:`DECISION_KEYS`, in that order)."""

    time_s: float
    cycle: int
    action: str | None
    action_index: int | None
    probs: dict[str, float]
    authority: str | None
    approval: str
    observation: dict[str, float]
    telemetry: dict[str, float]
    problems: list[str]


class EventRecord(TypedDict):
    """An event for the downlink: a command, a health line, a swap, an update's fate."""

    time_s: float
    kind: str
    detail: Mapping[str, object]


#: The keys of a decision record, in order.
DECISION_KEYS = tuple(DecisionRecord.__annotations__)


@dataclass(frozen=True)
class Recommendation:
    """One cycle's outcome.

    Attributes:
        decision: The decision record (keys :data:`DECISION_KEYS`).
        instructions: Operator instructions the action expands to (empty without one).
        command: The command record when the action is autonomous, else None.
    """

    decision: DecisionRecord
    instructions: tuple[str, ...]
    command: EventRecord | None


class Recommender:
    """Chooses the action and applies the authority settings.

    Args:
        policy: The numpy policy.
        spec: Observation spec (for the named observation in the record).
        instructions: Operator instructions per action name.
        authority: Authority per action.
    """

    def __init__(
        self,
        policy: NumpyPolicy,
        spec: ObservationSpec,
        instructions: dict[str, tuple[str, ...]],
        authority: AuthoritySettings,
    ):
        self.policy = policy
        self.names = spec.names
        self.instructions = instructions
        self.authority = authority

    def recommend(self, cycle: int, time_s: float, translation: Translation) -> Recommendation:
        probs = self.policy.probs(translation.observation)
        # A policy without masks (a stand-in with probs alone) masks nothing.
        masked = getattr(self.policy, "masked", lambda _obs: ())(translation.observation)
        index = int(np.argmax(probs))
        action = self.policy.action_names[index]
        level = self.authority.of(action)
        decision: DecisionRecord = {
            "time_s": float(time_s),
            "cycle": int(cycle),
            "action": action,
            "action_index": index,
            "probs": {a: float(p) for a, p in zip(self.policy.action_names, probs, strict=True)},
            "authority": level,
            "approval": "autonomous" if level == "autonomous" else "pending",
            "observation": {
                n: float(v) for n, v in zip(self.names, translation.observation, strict=True)
            },
            "telemetry": dict(translation.telemetry),
            # A recommendation's notes (an uptime reset), and the actions masks excluded.
            "problems": [*translation.notes, *(["masked: " + ", ".join(masked)] if masked else [])],
        }
        command: EventRecord | None = None
        if level == "autonomous":
            command = {
                "time_s": float(time_s),
                "kind": "command",
                "detail": {"cycle": int(cycle), "action": action, "action_index": index},
            }
        return Recommendation(decision, self.instructions.get(action, ()), command)

    @staticmethod
    def no_recommendation(
        cycle: int, time_s: float, problems: list[str], telemetry: dict[str, float] | None = None
    ) -> Recommendation:
        decision: DecisionRecord = {
            "time_s": float(time_s),
            "cycle": int(cycle),
            "action": None,
            "action_index": None,
            "probs": {},
            "authority": None,
            "approval": "none",
            "observation": {},
            "telemetry": dict(telemetry or {}),
            "problems": list(problems),
        }
        return Recommendation(decision, (), None)


def approved_text(command: EventRecord) -> str:
    """What an operator console shows for a command an operator's approval gave."""
    d = command["detail"]
    return (f"cycle {d['cycle']} t={d['decided_s']:g} s: COMMANDED (approved by "
            f"{d['approved_by']}, approval {d['approval']}) {d['action']}")


def operator_text(rec: Recommendation) -> str:
    """What an operator console shows for one cycle: the action, why, and what to do."""
    d = rec.decision
    if d["action"] is None:
        return f"cycle {d['cycle']} t={d['time_s']:g} s: NO RECOMMENDATION: " + "; ".join(
            d["problems"]
        )
    probs = ", ".join(f"{a} {p:.2f}" for a, p in d["probs"].items())
    verb = "COMMANDED (autonomous)" if d["approval"] == "autonomous" else "RECOMMEND (approve?)"
    lines = [f"cycle {d['cycle']} t={d['time_s']:g} s: {verb} {d['action']}  [{probs}]"]
    lines += [f"    {step}" for step in rec.instructions]
    return "\n".join(lines)
