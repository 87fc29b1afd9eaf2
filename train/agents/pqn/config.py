"""PQN's configuration: one typed, frozen, hashable dataclass, and its preset.

PQN (Gallici et al. 2024, "Simplifying Deep Temporal Difference Learning"; purejaxql's
`pqn_gymnax.py`) is Q-learning made for many parallel envs: no target network, and as
published no replay buffer; each iteration rolls every env out for `rollout_steps` steps with
the current epsilon-greedy policy, computes Q(lambda) returns from that rollout, and takes
`epochs` passes of `minibatches` gradient steps over it. A LayerNorm in every hidden layer keeps
it stable. Here the updates also see the last `replay_rollouts` rollouts with their targets (the
preset keeps 4-8: this scenario's budget needed it).

Counts are in the loop's units: an *iteration* is one rollout of `rollout_steps` steps of all
`n_envs` envs followed by its updates, so a run collects
`num_iterations * rollout_steps * n_envs` transitions.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from train.agents.config_base import (
    AT_LEAST_ONE,
    NON_NEGATIVE,
    POSITIVE,
    SHARE,
    UNIT,
    LearnerConfig,
)

LOSSES = ("mse", "huber")
TRACES = ("peng", "watkins")
MAX_EXPLORATION_DURATION = 20  # policy steps: an episode's length at most


@dataclasses.dataclass(frozen=True)
class PQNConfig(LearnerConfig):
    """Hyperparameters of one PQN run.

    Attributes:
        hidden_sizes: widths of the MLP's hidden layers (Dense -> LayerNorm -> ReLU).
        layer_norm: LayerNorm in the hidden layers (PQN's; off only to measure its effect).
        n_envs: environments stepped in parallel per run.
        rollout_steps: steps of every env per iteration (PQN's NUM_STEPS).
        num_iterations: rollouts (and update phases) in the run.
        epochs: passes over each rollout's transitions (NUM_EPOCHS).
        minibatches: gradient steps per pass over one rollout (NUM_MINIBATCHES); each takes
            rollout_steps * n_envs / minibatches transitions.
        replay_rollouts: rollouts kept, with the Q(lambda) targets computed when each was
            collected; each pass goes over all of them (replay_rollouts x minibatches gradient
            steps). 1 is PQN as published (each rollout is used for one iteration only).
        learning_rate: Adam's step size at the start.
        learning_rate_final: Adam's step size at the last update (linear in between, as
            purejaxql's `LR_LINEAR_DECAY`); equal to `learning_rate` for a constant rate.
        max_grad_norm: global gradient-norm clip.
        adam_eps: Adam's epsilon.
        gamma: discount factor (the paper's 0.95).
        lam: the Q(lambda) trace parameter: 0 gives one-step Q-learning targets, 1 the
            rollout's Monte-Carlo returns bootstrapped at its end.
        trace: "peng" (PQN's Q(lambda): the returns follow the behaviour policy) or "watkins"
            (the trace is cut after an exploratory action: greedy-policy returns).
        loss: "mse" (PQN's 0.5 (Q - G)^2) or "huber" (delta 1, as SB3's DQN).
        exploration_initial_eps, exploration_final_eps: epsilon at the start and after the
            decay (linear over the first `exploration_fraction` of the iterations).
        exploration_fraction: share of the iterations over which epsilon decays.
        exploration_spread: per-env exploration rates, Ape-X's (Horgan et al. 2018): env i
            of n acts with epsilon^(1 + spread i / (n - 1)), so some envs keep exploring while
            others act almost greedily (Ape-X: epsilon 0.4, spread 7); 0: every env uses
            epsilon.
        exploration_duration_mu: temporally-extended epsilon-greedy ("epsilon z-greedy",
            Dabney et al. 2021): an env that explores repeats its random action for z steps,
            z drawn from a zeta distribution P(z) ~ z^-mu on 1..`MAX_EXPLORATION_DURATION`
            (the paper's mu = 2), ending early where the episode ends; an env acts greedily
            only when no such random action is running. 0: plain epsilon-greedy (z = 1).
        select_every: every this many iterations (and after the last), score the greedy
            policy on `select_starts` fresh training-distribution starts per case and keep
            the best parameters so far as the run's result (SB3's `EvalCallback` with
            `best_model_save_path`); 0: the run's result is its last parameters.
        select_starts: jittered starts per case in each selection score (drawn from the
            run's own key, never the evaluation's starts).
        demo_starts: 0, or learn also from the planner's demonstrations
            (`train.demonstrations.scenario_demonstrations`: `jaxmerge.planning`'s best
            policies, with the information the run has, from the nominal start and this many
            jittered ones of every case; the model is used to make them): every gradient step
            adds, weighted by `demo_weight`, the TD loss of `demo_batch` demonstrated
            transitions (their Q(lambda) targets along the planner's episode, recomputed
            each iteration) and DQfD's large-margin loss (Hester et al. 2018) with margin
            `demo_margin`, which makes the planner's actions greedy.
        demo_batch: demonstrated transitions per gradient step.
        demo_weight: weight of the demonstrations' two losses.
        demo_margin: the margin loss's margin (reward units; Q-values here are 0-4).
        preset: the preset this config was made from (informative; "custom" otherwise).
    """

    hidden_sizes: tuple[int, ...] = (128, 128)
    layer_norm: bool = True
    n_envs: int = 64
    rollout_steps: int = 4
    num_iterations: int = 160
    epochs: int = 2
    minibatches: int = 1
    replay_rollouts: int = 8
    learning_rate: float = 1e-3
    learning_rate_final: float = 0.0
    max_grad_norm: float = 10.0
    adam_eps: float = 1e-8
    gamma: float = 0.95
    lam: float = 0.65
    trace: str = "peng"
    loss: str = "mse"
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    exploration_fraction: float = 0.3
    exploration_spread: float = 0.0
    exploration_duration_mu: float = 1.5
    select_every: int = 0
    select_starts: int = 4
    demo_starts: int = 0
    demo_batch: int = 128
    demo_weight: float = 1.0
    demo_margin: float = 0.1
    preset: str = "custom"

    algorithm: ClassVar[str] = "pqn"
    LEGACY_ALGORITHM: ClassVar[str] = "pqn"
    # Runs written before the demonstrations had none.
    ADDED_FIELDS: ClassVar[dict] = {"demo_starts": 0, "demo_batch": 128, "demo_weight": 1.0,
                                    "demo_margin": 0.1}
    # Each field's range or choices (`LearnerConfig` checks them, and every field's type).
    RULES: ClassVar[dict] = {
        "hidden_sizes": AT_LEAST_ONE, "n_envs": AT_LEAST_ONE, "rollout_steps": AT_LEAST_ONE,
        "num_iterations": AT_LEAST_ONE, "epochs": AT_LEAST_ONE, "minibatches": AT_LEAST_ONE,
        "replay_rollouts": AT_LEAST_ONE, "select_starts": AT_LEAST_ONE,
        "demo_batch": AT_LEAST_ONE, "select_every": NON_NEGATIVE, "demo_starts": NON_NEGATIVE,
        "learning_rate": POSITIVE, "learning_rate_final": NON_NEGATIVE,
        "max_grad_norm": POSITIVE, "adam_eps": POSITIVE, "gamma": UNIT, "lam": UNIT,
        "trace": TRACES, "loss": LOSSES, "exploration_initial_eps": UNIT,
        "exploration_final_eps": UNIT, "exploration_fraction": SHARE,
        "exploration_spread": NON_NEGATIVE, "exploration_duration_mu": NON_NEGATIVE,
        "demo_weight": NON_NEGATIVE, "demo_margin": NON_NEGATIVE}

    def __post_init__(self):
        super().__post_init__()  # every field's type and rule
        if (self.rollout_steps * self.n_envs) % self.minibatches:
            raise ValueError(f"minibatches ({self.minibatches}) must divide rollout_steps x "
                             f"n_envs ({self.rollout_steps} x {self.n_envs})")

    # ---------------------------------------------------------------- derived
    @property
    def env_steps_per_iteration(self) -> int:
        """Transitions per env per iteration."""
        return self.rollout_steps

    @property
    def total_steps(self) -> int:
        """Transitions collected per run."""
        return self.num_iterations * self.rollout_steps * self.n_envs

    @property
    def batch_size(self) -> int:
        """Transitions per gradient step."""
        return self.rollout_steps * self.n_envs // self.minibatches

    @property
    def updates_per_iteration(self) -> int:
        return self.epochs * self.replay_rollouts * self.minibatches

    @property
    def num_updates(self) -> int:
        """Gradient steps per run."""
        return self.num_iterations * self.updates_per_iteration

    def derived(self) -> dict[str, int]:
        """The loop's counts, for config.json."""
        return {"num_iterations": self.num_iterations, "num_updates_per_run": self.num_updates,
                "env_steps_per_run": self.total_steps, "batch_size": self.batch_size,
                "replay_transitions": self.replay_rollouts * self.rollout_steps * self.n_envs}

    def static_key(self) -> tuple:
        """The fields the compiled program is built from; configs equal here share one program
        (the others are traced inputs, `train.agents.pqn.train.Hyper`)."""
        return ("pqn", self.hidden_sizes, self.layer_norm, self.n_envs, self.rollout_steps,
                self.epochs, self.minibatches, self.replay_rollouts, self.loss,
                self.select_every, self.select_starts, self.exploration_duration_mu > 0,
                self.trace, self.demo_starts, self.demo_batch)


# The preset, measured at two scales (docs/presets.md, "How the PQN preset was chosen"): 64 envs
# per run (`train.reproduce`'s default: 20 seeds x 2 scenarios in one program) and 4096 (the
# main job). Every run keeps at least MIN_TRANSITIONS_PER_ITERATION transitions per iteration
# (64 envs: rollouts of 4 steps) and a replay of the last rollouts: at or below that many
# envs' worth of data, 160 iterations, 8 rollouts kept, 2 passes of batch 256 over them (2,560
# updates); above it (4096 envs: rollouts of one step), 100 iterations, 4 rollouts kept, one
# pass of batch 512 (3,200 updates). Sizes in between follow the same two rules, untested.
PQN_N_ENVS = 64
MIN_TRANSITIONS_PER_ITERATION = 256
SMALL = {"num_iterations": 160, "replay_rollouts": 8, "epochs": 2, "batch": 256}
LARGE = {"num_iterations": 100, "replay_rollouts": 4, "epochs": 1, "batch": 512}


def pqn(n_envs: int = PQN_N_ENVS) -> PQNConfig:
    """The PQN preset at `n_envs` envs per run (the defaults of `PQNConfig` elsewhere).

    Examples: 64 envs, rollouts of 4 steps, 160 iterations (40,960 env steps per run, about the
    paper's 40,000; 2,560 updates of batch 256); 4096 envs, rollouts of 1 step, 100 iterations
    (409,600 env steps per run; 3,200 updates of batch 512).
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}")
    rollout_steps = max(1, MIN_TRANSITIONS_PER_ITERATION // n_envs)
    transitions = rollout_steps * n_envs
    scale = SMALL if transitions <= MIN_TRANSITIONS_PER_ITERATION else LARGE
    batch = min(scale["batch"], transitions)
    while transitions % batch:  # minibatches must cut a rollout evenly
        batch -= 1
    return PQNConfig(n_envs=n_envs, rollout_steps=rollout_steps,
                     num_iterations=scale["num_iterations"],
                     replay_rollouts=scale["replay_rollouts"], epochs=scale["epochs"],
                     minibatches=transitions // batch, preset="pqn")


# PQN that also learns from the planner's demonstrations (docs/presets.md, "Planner
# demonstrations"): the planner's best policies from the nominal and 8 jittered starts of
# every case, with the information the run has (`jaxmerge.planning`'s "intent" level with
# sharing, "none" without). Training uses the exact model through them: the name says so.
PLANNER_DEMO_STARTS = 8


def pqn_planner(n_envs: int = PQN_N_ENVS) -> PQNConfig:
    """The `pqn` preset at `n_envs` envs per run, learning also from the planner's
    demonstrations (`PLANNER_DEMO_STARTS` jittered starts per case besides the nominal)."""
    return pqn(n_envs).replace(demo_starts=PLANNER_DEMO_STARTS, preset="pqn-planner")
