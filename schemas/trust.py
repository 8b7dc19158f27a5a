"""The mission file's ``trust:`` section: what an action type must show to be promoted from
``recommend`` to ``autonomous``, and what demotes it at once.

Every window is mission time (the decision records' clock), so an emulated month counts as a
month. Example::

    trust:
      outcome_decisions: 6
      demote_when: {battery_below: 0.2, wheel_above: 0.9, rejection_streak: 3}
      actions:
        drift: {min_reviewed: 200, min_agreement: 0.98,
                max_rejections_last: {count: 0, window: "14 day"},
                min_days_recommend: 30, requires_gate: true}

An action without an entry is never promoted (``pipeline ops promote`` refuses it).
"""

from __future__ import annotations

from pydantic import Field, field_serializer

from schemas.quantity import Q
from schemas.specs import Frozen


class RejectionLimit(Frozen):
    """At most ``count`` rejections of the action's recommendations within ``window``.

    Attributes:
        count: Rejections allowed.
        window: [s] Mission time looked back from the ledger's latest decision.
    """

    count: int = Field(default=0, ge=0)
    window: Q("time", positive=True) = 14 * 86400.0  # type: ignore[valid-type]

    @field_serializer("window")
    def _with_unit(self, v: float) -> str:  # a dump validates again (a bare number would not)
        return f"{v!r} s"


class ActionTrust(Frozen):
    """What one action type must show before it is promoted.

    Attributes:
        min_reviewed: Recommendations of this action an operator reviewed (approved,
            rejected or overrode) while it was in ``recommend``.
        min_agreement: [1] Share of the reviewed ones the operator approved (neither
            rejected nor overridden).
        max_rejections_last: The recent-rejection limit.
        min_days_recommend: [day] Mission time the action has spent in ``recommend`` (since
            its first recommendation or its last demotion).
        requires_gate: The flying bundle passed its validation gate.
    """

    min_reviewed: int = Field(default=200, ge=1)
    min_agreement: float = Field(default=0.98, ge=0.0, le=1.0)
    max_rejections_last: RejectionLimit = RejectionLimit()
    min_days_recommend: float = Field(default=30.0, ge=0.0)
    requires_gate: bool = True


class DemoteWhen(Frozen):
    """What flags a promoted action for demotion at once (``pipeline ops status`` shows it).

    Attributes:
        battery_below: [1] Battery charge fraction under which an outcome is inside the margin.
        wheel_above: [1] Wheel speed fraction (of its maximum) over which an outcome is
            inside the margin.
        rejection_streak: Consecutive rejections of the action's recommendations.
    """

    battery_below: float = Field(default=0.2, ge=0.0, le=1.0)
    wheel_above: float = Field(default=0.9, ge=0.0, le=1.0)
    rejection_streak: int = Field(default=3, ge=1)


class Trust(Frozen):
    """The ``trust:`` section.

    Attributes:
        outcome_decisions: N: an autonomous or approved command's outcome is the battery and
            wheel margins over the next N decisions.
        demote_when: Demotion rules, for every action.
        actions: Per action name, its promotion criteria.
    """

    outcome_decisions: int = Field(default=6, ge=1)
    demote_when: DemoteWhen = DemoteWhen()
    actions: dict[str, ActionTrust] = {}
