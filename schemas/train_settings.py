"""The ``train:`` section: the algorithm, where training episodes start, the warm start."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from schemas.quantity import Q
from schemas.spacecraft import Range, charge_range, wheel_fraction_range, wheel_saturation_range
from schemas.specs import Frozen


class TrainingStarts(Frozen):
    """Where training episodes begin ("exploring starts"), when not where the mission's do.

    The held-out checkpoint evaluation and the validate stage keep the mission's own
    ``battery.initial_charge`` and ``episode.initial``; only the learner's episodes start here.
    Starting across the whole range the validate stage samples (an empty battery, wheels near
    their limit) lets the agent learn what to do there instead of extrapolating.

    Attributes:
        battery_charge: Charge fraction at reset (default: ``battery.initial_charge``).
        wheel_speed_fraction: Each wheel's speed fraction at reset (default:
            ``episode.initial.wheel_speed_fraction``).
        max_body_rate: [rad/s] Each body-rate component at reset is drawn from +-this (default:
            ``episode.initial.max_body_rate``). A tumbling start keeps the agent from reading
            a high body rate as "all is well" (it tumbles only while it drifts, and it drifts
            when healthy).
        wheels_together: Probability that a reset draws every wheel at one saturation (each
            its own sign) instead of each wheel on its own, as the validate stage's
            ``wheel_saturation`` feature sets them (:mod:`twin.starts`): drawn independently,
            all wheels are high together in almost no start (derived: 0.25; ``null``: the
            mission's ``episode.initial.wheels_together``).
        wheels_together_saturation: The range that saturation is drawn from (derived: where
            the wheels-high case starts to 5 % past it, at most 95 %).
    """

    battery_charge: Range | None = None
    wheel_speed_fraction: Range | None = None
    max_body_rate: Q("angular_velocity") | None = None  # type: ignore[valid-type]
    wheels_together: float | None = Field(default=None, ge=0, le=1)
    wheels_together_saturation: Range | None = None

    _charge = field_validator("battery_charge")(charge_range)
    _wheels = field_validator("wheel_speed_fraction")(wheel_fraction_range)
    _saturation = field_validator("wheels_together_saturation")(wheel_saturation_range)


RULE_THRESHOLDS = (
    "battery_low", "charge_until", "wheels_high", "wheels_critical", "desat_until", "battery_critical",
)
"""Thresholds of the twin's rule-based policy (fractions; see ``twin.baselines.RuleBasedPolicy``)."""


class WarmStart(Frozen):
    """Behaviour cloning before PPO ("kickstarting"): the actor first learns a teacher's choices,
    then PPO improves on them under the mission's reward.

    PPO from scratch must discover that the battery and the wheels matter from a reward that
    says so only weakly (the research's agent never did). A warm-started actor reads them from
    its first update; PPO then keeps what pays and changes what does not. The teacher's states
    come from the learner's own episodes (``train.starts``), with a share of random actions so
    that states an imperfect student reaches are labelled too.

    Attributes:
        teacher: ``rule_based``: the twin's rule-based policy.
        thresholds: The teacher's thresholds (names in :data:`RULE_THRESHOLDS`, fractions);
            unset ones keep the baseline's (derived: ``battery_critical`` at the top of the
            ``battery_low_sunlit_charge`` case's battery range).
        states: Teacher-labelled states to collect (derived: ``train.timesteps``).
        explore: Probability that a collection step takes a random action instead of the
            teacher's (the label stays the teacher's).
        start_share: Share of ``states`` that are the learner's starts themselves: fresh
            resets (``train.starts``), each labelled as drawn. A rollout leaves its start
            within a few decisions (the teacher dumps high wheels at once), so the corners
            only the starts reach (every wheel high in eclipse) would otherwise be a few
            states in a million.
        epochs: Passes of cross-entropy fitting over the states.
        batch_size: Minibatch size of the fitting.
        learning_rate: Adam learning rate of the fitting.
        critic_updates: PPO updates at the start with the actor frozen, so the critic learns
            the cloned policy's values before its advantages move the actor.
    """

    teacher: Literal["rule_based"] = "rule_based"
    thresholds: dict[str, float] = Field(default_factory=dict)
    states: int = Field(default=200_000, gt=0)
    explore: float = Field(default=0.2, ge=0, lt=1)
    start_share: float = Field(default=0.1, ge=0, lt=1)
    epochs: int = Field(default=30, gt=0)
    batch_size: int = Field(default=1024, gt=0)
    learning_rate: float = Field(default=1e-3, gt=0)
    critic_updates: int = Field(default=10, ge=0)

    @field_validator("thresholds")
    @classmethod
    def _known(cls, value: dict[str, float]) -> dict[str, float]:
        for name, level in value.items():
            if name not in RULE_THRESHOLDS:
                raise ValueError(f"unknown threshold {name!r}; expected one of {', '.join(RULE_THRESHOLDS)}")
            if not 0.0 <= level <= 1.5:
                raise ValueError(f"threshold {name!r} is a fraction; expected 0 .. 1.5, got {level:g}")
        return value


Algorithm = Literal["ppo", "a2c", "dqn", "maskable_ppo", "recurrent_ppo", "rule_based"]
"""The learners ``train.algorithm`` names (see ``pipeline.training.algorithms``)."""

#: Algorithms named in :data:`Algorithm` whose learner is not built yet.
NOT_BUILT: dict[str, str] = {}


class RecurrentSettings(Frozen):
    """RecurrentPPO only (``train.algorithm: recurrent_ppo``): the LSTM in front of the actor's
    and the critic's ``net_arch``; the PPO fields come from :class:`TrainSettings`.

    Attributes:
        lstm_hidden_size: Units per LSTM layer.
        lstm_layers: Stacked LSTM layers.
        steady_steps: The probabilities *at* an input (the validate stage's sampling, the
            plots, the explanations) are those after this many decisions holding the input
            from the zero state; 1 is the first decision after a reset.
    """

    lstm_hidden_size: int = Field(default=32, gt=0)
    lstm_layers: int = Field(default=1, gt=0)
    steady_steps: int = Field(default=8, gt=0)


class DqnSettings(Frozen):
    """DQN only (``train.algorithm: dqn``); the shared fields (learning rate, gamma, network,
    batch size) come from :class:`TrainSettings`.

    A DQN policy has Q values, not probabilities. The validate stage, its plots and the onboard
    runtime read ``softmax(Q / temperature)`` as its action probabilities; the greedy action
    (what flies) is their argmax, whatever the temperature.

    Attributes:
        buffer_size: Replay buffer size in transitions.
        learning_starts: Transitions collected before the first gradient step.
        gradient_steps: Gradient steps per collection of ``n_envs * n_steps`` transitions (the
            collection is the unit of the checkpoint cadence, as a PPO update is).
        target_update_interval: Environment steps between target network updates.
        exploration_fraction: Share of ``timesteps`` over which epsilon falls to its final value.
        exploration_final_eps: Final epsilon of the epsilon-greedy collection.
        temperature: The softmax temperature of the Q values that gives the probabilities, in
            the learner's (scaled) reward units.
    """

    buffer_size: int = Field(default=200_000, gt=0)
    learning_starts: int = Field(default=5_000, ge=0)
    gradient_steps: int = Field(default=64, gt=0)
    target_update_interval: int = Field(default=10_000, gt=0)
    exploration_fraction: float = Field(default=0.3, gt=0, le=1)
    exploration_final_eps: float = Field(default=0.02, ge=0, le=1)
    temperature: float = Field(default=1.0, gt=0)


class TrainSettings(Frozen):
    """Training (stable-baselines3 and sb3-contrib), or the mission's rule.

    The defaults are lime's recipe, the one that passes the gate; the numbers that depend on the
    mission (``gamma``, ``checkpoint_every_episodes``, ``eval_duration``, ``starts``,
    ``warm_start``) are derived from it where the mission is known, for the fields the file
    leaves unset (:mod:`schemas.derived_train`; ``pipeline check`` prints them with their rule).

    Attributes:
        algorithm: ``ppo`` (default), ``a2c``, ``dqn``, ``maskable_ppo`` (PPO that never
            samples an action whose ``requires`` precondition fails), or ``rule_based``
            (no training: the mission's rule-based policy with ``warm_start.thresholds``
            flies through the same bundle). ``recurrent_ppo``: PPO with an LSTM actor (see :class:`RecurrentSettings`).
        timesteps: Total environment steps per seed.
        n_envs: Batched environments in the vector env.
        n_steps: Steps per environment per update.
        batch_size: Minibatch size.
        n_epochs: Optimisation epochs per update.
        learning_rate: Adam learning rate (at the start, with ``lr_schedule: linear``).
        lr_schedule: ``constant``, or ``linear``: the rate falls in a straight line to a tenth
            of ``learning_rate`` at ``timesteps`` (late updates stop undoing a good policy).
        gamma: Discount factor (derived: a five-orbit horizon in decisions).
        gae_lambda: GAE lambda.
        ent_coef: Entropy bonus.
        clip_range: PPO clip range.
        net_arch: Hidden layer sizes of policy and value networks.
        activation: Hidden activation.
        seeds: One training run per seed.
        episode_duration: [s] Training episodes are cut at this length (random starts).
        starts: Where training episodes begin (see :class:`TrainingStarts`; derived: battery
            5-100 %, wheels to 5 % past the wheels-high case, a quarter of the starts with
            every wheel in that case, 6 deg/s).
        warm_start: Behaviour cloning of a teacher before PPO (see :class:`WarmStart`); its
            result is checkpoint 0, scored like every other (derived: the rule-based teacher;
            ``warm_start: null`` trains from scratch).
        checkpoint_every_episodes: Checkpoint cadence, in training episodes summed over all
            envs (``episode_duration / decision_interval`` env steps each), rounded up to whole
            PPO updates. A killed run loses at most this much training (derived: the budget
            over four checkpoints, rounded up to tens).
        eval_episodes: Held-out seeded episodes per checkpoint evaluation.
        eval_duration: [s] Length of those episodes (derived: the mission's full episode).
            Shorter is cheaper per checkpoint; the validate stage still scores the chosen
            policy on full-length episodes.
        reward_scale: PPO learns from rewards times this: the survival term is normalised by
            the episode's length, so a surviving training episode earns 100 whatever its
            number of steps (the value net learns poorly from the raw ~1e-4 per-step rewards).
            ``null``: the steps of one training episode (survival worth 1 per step). Reported
            returns are raw.
        dqn: DQN's own settings (see :class:`DqnSettings`).
        recurrent: RecurrentPPO's own settings (see :class:`RecurrentSettings`).
        torch_threads: Torch intra-op threads.
        tensorboard: Also write a TensorBoard log directory.
    """

    algorithm: Algorithm = "ppo"
    timesteps: int = Field(default=1_000_000, gt=0)
    n_envs: int = Field(default=64, gt=0)
    n_steps: int = Field(default=128, gt=0)
    batch_size: int = Field(default=1024, gt=0)
    n_epochs: int = Field(default=10, gt=0)
    learning_rate: float = Field(default=3e-4, gt=0)
    lr_schedule: Literal["constant", "linear"] = "linear"
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, gt=0, le=1)
    ent_coef: float = Field(default=0.001, ge=0)
    clip_range: float = Field(default=0.2, gt=0)
    net_arch: tuple[int, ...] = (64, 64)
    activation: Literal["tanh", "relu"] = "tanh"
    seeds: tuple[int, ...] = (0,)
    episode_duration: Q("time", positive=True) = 10 * 86400.0  # type: ignore[valid-type]
    starts: TrainingStarts = TrainingStarts()
    warm_start: WarmStart | None = None
    checkpoint_every_episodes: int = Field(default=5, gt=0)
    eval_episodes: int = Field(default=16, gt=0)
    eval_duration: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    reward_scale: float | None = Field(default=100.0, gt=0)
    dqn: DqnSettings = DqnSettings()
    recurrent: RecurrentSettings = RecurrentSettings()
    torch_threads: int = Field(default=1, gt=0)
    tensorboard: bool = False

    @field_validator("algorithm")
    @classmethod
    def _built(cls, value: str) -> str:
        if value in NOT_BUILT:
            raise ValueError(NOT_BUILT[value])
        return value
