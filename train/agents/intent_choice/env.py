"""`IntentChoice`: `jaxmerge.IntentMerge` whose episodes start with the sender's chosen intent.

At every reset the sender (AV 2) sees the initial configuration (the humans' jittered starts:
`context_of`), picks one of the 10 intent cases of `scenario.CASES` (an intent with its
trigger position), and commits to it: the episode is `IntentMerge.reset_case(key, case)`,
so the existing sender rule executes it and the receiver observes it when sharing is on
(zeros otherwise), exactly as in the paper's scenario. How it picks, per run (`params.mode`):

- `LEARN`: epsilon-greedy on the bandit carried in `params.sender` (`bandit.choose`), for
  the objective own return + `params.omega` x receiver's return, among `params.allowed`
  (all ten cases unless a run restricts them);
- `PAPER`: the paper's training distribution (intent uniform over the four, then its trigger
  uniform over its three: `PAPER_CASE_PROBABILITIES`), the baseline "intent drawn at random";
- `FIXED`: always `params.case`.

Everything the choice needs is a traced input (`ChoiceParams`), so one compiled program
serves every mode, omega and bandit: nothing re-compiles per choice.

The humans' start depends on the reset key only, not on the case (`IntentMerge.reset_case`
draws it from the key before it reads the case), so the context is read from the start of
case 0 and the chosen case's start has the same humans; a run's episodes with the same key
have the same humans whatever the sender picks.

`step` is `IntentMerge.auto_reset(env.transition(...), this env's reset)`: `info` gains the
finished episode's `episode_case` (int), `episode_context` (CONTEXT_DIM,) and
`episode_sender_crashed` beside the base env's `episode_return` (the receiver's) and
`episode_sender_return`, so that PQN's `Trainer.step_with_rollout` hands them back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from jaxmerge import IntentMerge
from jaxmerge import scenario as sc
from jaxmerge.state import EnvParams, EnvState
from train.agents.intent_choice import bandit
from train.evaluation import CASE_LABELS

MODES = ("learn", "paper", "fixed")
LEARN, PAPER, FIXED = range(len(MODES))
SENDER_STREAM = 0x5E2D  # fold_in tag of the sender's draws (the reset key itself draws humans)

# P(case) under the paper's training draw (`IntentMerge.reset`): IDLE 1/4, every other case
# 1/12. The "paper setting" baseline is evaluated with these weights.
PAPER_CASE_PROBABILITIES = np.array(
    [1.0 / len(sc.INTENTS) / max(len(sc.TRIGGERS[intent]), 1) for intent, _ in sc.CASES])

_HUMAN_S = np.array([s for _, s, _ in sc.HUMAN_STARTS])
_HUMAN_SPEED = np.array([v for _, _, v in sc.HUMAN_STARTS])
# The humans start on a-b lanes, which begin at x = 0: their x is their s along the lane.
assert all(sc.LANES[lane].x0 == 0.0 and not sc.LANES[lane].sine for lane, _, _ in
           sc.HUMAN_STARTS)


def allowed_cases(run: dict[str, Any]) -> list[int] | None:
    """The case indices a run's sender may choose from: its "cases" ("+"-joined labels of
    `scenario.CASES`, e.g. "IDLE+LANE_LEFT@220"), or None (all) where it has none."""
    if not run.get("cases"):
        return None
    return [CASE_LABELS.index(label) for label in run["cases"].split("+")]


def context_of(state: EnvState) -> jax.Array:
    """(CONTEXT_DIM,) = (8,) float32, what the sender sees of an episode's start: the four
    humans' start offsets from their nominal s (/ HUMAN_S_JITTER = 5 m), then their speed
    offsets (/ HUMAN_SPEED_JITTER = 1 m/s), each in [-1, 1] (0 at the nominal start).
    Read back from the state at the reset (before any step)."""
    humans = slice(2, 2 + sc.NUM_HUMANS)
    s = state.vehicles.position[humans, 0]
    speed = state.vehicles.speed[humans]
    return jnp.concatenate([(s - _HUMAN_S) / sc.HUMAN_S_JITTER,
                            (speed - _HUMAN_SPEED) / sc.HUMAN_SPEED_JITTER]).astype(jnp.float32)


@flax.struct.dataclass
class ChoiceParams:
    """Traced parameters of `IntentChoice` (one run's; vmapped runs add a leading axis).

    Attributes:
        env: the base env's params (sharing, jitter).
        mode: () int32, `LEARN`, `PAPER` or `FIXED`.
        case: () int32, the case of `FIXED` (index into `scenario.CASES`).
        omega: () float32 in [0, 1], the weight of the receiver's return in the sender's
            objective (`LEARN`).
        sender: the bandit's parameters (`LEARN`), set by the trainer every iteration.
        epsilon: () float32, the sender's exploration rate (`LEARN`), set likewise.
        allowed: (NUM_ARMS,) bool, the cases the sender may choose from (`LEARN`; default
            all ten).
    """

    env: EnvParams
    mode: jax.Array
    case: jax.Array
    omega: jax.Array
    sender: bandit.BanditParams
    epsilon: jax.Array
    allowed: jax.Array


@flax.struct.dataclass
class ChoiceState:
    """The base env's state and the sender's choice for the running episode.

    Attributes:
        env: `jaxmerge` `EnvState`.
        case: () int32 the case chosen at this episode's reset.
        context: (CONTEXT_DIM,) float32 the context it was chosen from.
    """

    env: EnvState
    case: jax.Array
    context: jax.Array


class IntentChoice:
    """The scenario with the sender's choice at every reset (see the module docstring).

    Args:
        env: the base env (default `jaxmerge.IntentMerge()`).
    """

    def __init__(self, env: IntentMerge | None = None):
        self.env = IntentMerge() if env is None else env
        self.num_actions = self.env.num_actions
        self.obs_dim = self.env.obs_dim

    @property
    def default_params(self) -> ChoiceParams:
        """The paper's setting (`PAPER`), with sharing, before any learning."""
        return self.params(mode="paper")

    def params(self, mode: str = "paper", case: int | None = None, omega: float | None = None,
               sharing: bool = True, cases: Sequence[int] | None = None) -> ChoiceParams:
        """One run's params from its description (the bandit untrained, epsilon 1); `cases`
        (indices into `scenario.CASES`, mode "learn" only) restricts the sender's choice."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if (mode == "fixed") != (case is not None):
            raise ValueError(f"a case is given with mode 'fixed' and only then (mode {mode!r}, "
                             f"case {case!r})")
        if case is not None and not 0 <= case < bandit.NUM_ARMS:
            raise ValueError(f"case must index scenario.CASES (0..{bandit.NUM_ARMS - 1}), got "
                             f"{case}")
        if omega is not None and not 0.0 <= omega <= 1.0:
            raise ValueError(f"omega must lie in [0, 1], got {omega}")
        if cases is not None:
            if mode != "learn":
                raise ValueError(f"cases restrict a learning sender only (mode {mode!r})")
            if not cases or not all(0 <= k < bandit.NUM_ARMS for k in cases):
                raise ValueError(f"cases must be a non-empty list of indices into "
                                 f"scenario.CASES (0..{bandit.NUM_ARMS - 1}), got {cases}")
        allowed = (np.ones(bandit.NUM_ARMS, bool) if cases is None
                   else np.isin(np.arange(bandit.NUM_ARMS), list(cases)))
        return ChoiceParams(
            env=self.env.default_params.replace(sharing=jnp.asarray(bool(sharing))),
            mode=jnp.asarray(MODES.index(mode), jnp.int32),
            case=jnp.asarray(0 if case is None else case, jnp.int32),
            omega=jnp.asarray(0.0 if omega is None else omega, jnp.float32),
            sender=bandit.init().params, epsilon=jnp.asarray(1.0, jnp.float32),
            allowed=jnp.asarray(allowed))

    def run_params(self, run: dict[str, Any]) -> ChoiceParams:
        """The params of a `train.experiment` run: {"sharing", "mode", "case", "omega"}, and
        "cases" (the allowed cases' labels, "+"-joined) where the sender is restricted."""
        return self.params(mode=run["mode"], case=run.get("case"), omega=run.get("omega"),
                           sharing=run["sharing"], cases=allowed_cases(run))

    # ------------------------------------------------------------------ the choice
    def choose(self, key: jax.Array, context: jax.Array, params: ChoiceParams) -> jax.Array:
        """() int32 the case the sender picks for this context (by `params.mode`)."""
        learn_key, paper_key = jax.random.split(key)
        learned = bandit.choose(learn_key, params.sender, context, params.omega, params.epsilon,
                                params.allowed)
        paper = jax.random.choice(paper_key, bandit.NUM_ARMS,
                                  p=jnp.asarray(PAPER_CASE_PROBABILITIES, jnp.float32))
        return jnp.select([params.mode == LEARN, params.mode == PAPER],
                          [learned, paper.astype(jnp.int32)], params.case)

    def reset(self, key: jax.Array, params: ChoiceParams):
        """A jittered start (from `key`, as `IntentMerge.reset_case`), the sender's choice
        from its context, and that case's start. Returns (obs (obs_dim,), ChoiceState)."""
        _, start = self.env.reset_case(key, 0, params.env)  # the humans: the key's only
        context = context_of(start)
        case = self.choose(jax.random.fold_in(key, SENDER_STREAM), context, params)
        return self.reset_case(key, case, params, context)

    def reset_case(self, key: jax.Array, case, params: ChoiceParams,
                   context: jax.Array | None = None):
        """`IntentMerge.reset_case(key, case, params.env)` as this env's (obs, ChoiceState)."""
        obs, state = self.env.reset_case(key, case, params.env)
        context = context_of(state) if context is None else context
        return obs, ChoiceState(env=state, case=jnp.asarray(case, jnp.int32), context=context)

    def step(self, key: jax.Array, state: ChoiceState, action, params: ChoiceParams):
        """One policy step with auto-reset to a new choice (gymnax API; see the module
        docstring for the `info` it adds)."""
        transition = self.env.transition(state.env, action)
        reset_obs, reset_state = self.reset(key, params)
        obs, env_state, reward, terminated, truncated, info = self.env.auto_reset(
            transition, (reset_obs, reset_state.env))
        done = info["done"]
        info = dict(info, episode_case=state.case, episode_context=state.context,
                    episode_sender_crashed=transition[1].vehicles.crashed[1])
        state = ChoiceState(env=env_state,
                            case=jnp.where(done, reset_state.case, state.case),
                            context=jnp.where(done, reset_state.context, state.context))
        return obs, state, reward, terminated, truncated, info
