"""`IntentChoice`: a merge env whose episodes start with the senders' chosen case.

The base env is the paper's `jaxmerge.IntentMerge` (default; one receiver, AV 1, and one
sender, AV 2) or a layout's `jaxmerge.env.MultiAgentMerge` (K receivers, M senders). At every
reset the senders see the initial configuration (the humans' jittered starts: `context_of`),
pick one of the layout's senders' cases (`Layout.cases`: on the paper's layout the 10 intent
cases of `scenario.CASES`, an intent with its trigger position; on a layout with M senders
one (intent, trigger) per sender), and commit to it: the episode is the base env's
`reset_case(key, case)`, so the existing sender rule executes it and the receivers observe
it when sharing is on (zeros otherwise), exactly as in the layout's scenario. How they pick,
per run (`params.mode`):

- `LEARN`: epsilon-greedy on the bandit carried in `params.sender` (`bandit.choose`), for
  the objective senders' return + `params.omega` x receivers' return (each the mean over the
  layout's senders, and over its receivers), among `params.allowed` (every case unless a run
  restricts them);
- `PAPER`: the layout's own draw of the senders' intents and triggers
  (`Layout.case_weights`; on the paper's layout the intent uniform over the four, then its
  trigger uniform over its three), the baseline "intent drawn at random";
- `FIXED`: always `params.case`.

Everything the choice needs is a traced input (`ChoiceParams`), so one compiled program
serves every mode, omega and bandit: nothing re-compiles per choice.

The humans' start depends on the reset key only, not on the case (`reset_case` draws it from
the key before it reads the case), so the context is read from the start of case 0 and the
chosen case's start has the same humans; a run's episodes with the same key have the same
humans whatever the senders pick.

`step` is the base env's `auto_reset(env.transition(...), this env's reset)`: `info` gains the
finished episode's `episode_case` (int), `episode_context` (context_dim,) and
`episode_sender_crashed` (a sender crashed) beside the base env's `episode_return` (the
receivers') and `episode_sender_return` (the senders'), so that the receivers' trainer
(PQN's or the multi-agent PQN's `step_with_rollout`) hands them back.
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
from jaxmerge.env import MultiAgentMerge
from jaxmerge.layout import case_label
from jaxmerge.state import EnvParams, EnvState
from train.agents.intent_choice import bandit

MODES = ("learn", "paper", "fixed")
LEARN, PAPER, FIXED = range(len(MODES))
SENDER_STREAM = 0x5E2D  # fold_in tag of the sender's draws (the reset key itself draws humans)
# The info entries of a finished episode that the receivers' trainer keeps for the senders.
EPISODE_INFO = ("episode_case", "episode_context", "episode_sender_return",
                "episode_sender_crashed")


def cases_separator(labels: Sequence[str]) -> str:
    """How a run's "cases" joins the labels of its allowed cases: "+" on a layout of one
    sender (as the paper's runs were written: "IDLE+LANE_LEFT@220"), "," where a label has a
    "+" of its own (a case of several senders, "IDLE+FASTER@190")."""
    return "," if any("+" in label for label in labels) else "+"


def allowed_cases(run: dict[str, Any], labels: Sequence[str]) -> list[int] | None:
    """The case indices a run's senders may choose from: its "cases" (labels of the layout's
    cases, `labels`, joined by `cases_separator`), or None (all) where it has none."""
    if not run.get("cases"):
        return None
    return [list(labels).index(label) for label in run["cases"].split(cases_separator(labels))]


@flax.struct.dataclass
class ChoiceParams:
    """Traced parameters of `IntentChoice` (one run's; vmapped runs add a leading axis).

    Attributes:
        env: the base env's params (sharing, jitter).
        mode: () int32, `LEARN`, `PAPER` or `FIXED`.
        case: () int32, the case of `FIXED` (index into the layout's cases).
        omega: () float32 in [0, 1], the weight of the receiver's return in the sender's
            objective (`LEARN`).
        sender: the bandit's parameters (`LEARN`), set by the trainer every iteration.
        epsilon: () float32, the sender's exploration rate (`LEARN`), set likewise.
        allowed: (A,) bool, the cases the senders may choose from (`LEARN`; default all).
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
        context: (context_dim,) float32 the context it was chosen from.
    """

    env: EnvState
    case: jax.Array
    context: jax.Array


class IntentChoice:
    """A layout's scenario with the senders' choice at every reset (module docstring).

    Args:
        env: the base env: `jaxmerge.IntentMerge()` (default; the paper's scenario, one
            receiver) or a `jaxmerge.env.MultiAgentMerge` of any layout (K receivers).
    """

    def __init__(self, env: IntentMerge | MultiAgentMerge | None = None):
        self.env = IntentMerge() if env is None else env
        if not isinstance(self.env, IntentMerge | MultiAgentMerge):
            raise TypeError(f"IntentChoice needs an IntentMerge or a MultiAgentMerge, got "
                            f"{type(self.env).__name__}")
        self.multi_agent = isinstance(self.env, MultiAgentMerge)
        self.layout = layout = self.env.layout
        if layout.num_senders < 1:
            raise ValueError(f"layout {layout.name!r} has no senders: no intent to choose")
        self.num_actions = self.env.num_actions
        self.cases = layout.cases
        self.labels = tuple(case_label(case) for case in self.cases)
        self.num_arms = len(self.cases)
        self.case_probabilities = layout.case_weights()  # (A,), the `PAPER` mode's draw
        humans = layout.humans
        self.context_dim = 2 * len(humans)
        self.context_labels = tuple(f"{name}: start offset" for name in self.human_names) + \
            tuple(f"{name}: speed offset" for name in self.human_names)
        self._humans = layout.group_slices()["humans"]
        self._senders = layout.group_slices()["senders"]
        # Each human's lane start x0 (every lane runs along +x: x = x0 + s), nominal s and
        # speed, and the half-widths of its jitter (1 where it has none: its offset is then 0).
        self._human_x0 = np.array([sc.LANES[h.lane].x0 for h in humans])
        self._human_s = np.array([h.s for h in humans])
        self._human_speed = np.array([h.speed for h in humans])
        self._s_scale = np.array([h.s_jitter or 1.0 for h in humans])
        self._speed_scale = np.array([h.speed_jitter or 1.0 for h in humans])
        if self.multi_agent:
            self.num_agents, self.obs_shape = self.env.num_agents, self.env.obs_shape
        else:
            self.obs_dim = self.env.obs_dim

    @property
    def human_names(self) -> tuple[str, ...]:
        """Each human as the context labels name it: "human 1 (left lane, 70 m)"."""
        def lane_name(lane: int) -> str:
            start, _, index = sc.LANE_INDICES[lane]
            return "ramp" if start in "jk" else ("left", "right", "merge")[index] + " lane"

        return tuple(f"human {i + 1} ({lane_name(h.lane)}, {h.s:g} m)"
                     for i, h in enumerate(self.layout.humans))

    @property
    def default_params(self) -> ChoiceParams:
        """The layout's own draw (`PAPER`), with sharing, before any learning."""
        return self.params(mode="paper")

    def human_starts(self, state: EnvState) -> tuple[jax.Array, jax.Array]:
        """The humans' (H,) s along their lanes (m) and (H,) speeds (m/s) in `state`."""
        return (state.vehicles.position[self._humans, 0] - self._human_x0,
                state.vehicles.speed[self._humans])

    def context_of(self, state: EnvState) -> jax.Array:
        """(context_dim,) float32, what the senders see of an episode's start: each human's
        start offset from its nominal s (/ its s jitter, 5 m on the shipped layouts), then its
        speed offset (/ its speed jitter, 1 m/s), each in [-1, 1] (0 at the nominal start).
        Read back from the state at the reset (before any step)."""
        s, speed = self.human_starts(state)
        return jnp.concatenate([(s - self._human_s) / self._s_scale,
                                (speed - self._human_speed) / self._speed_scale]
                               ).astype(jnp.float32)

    def avail_actions(self, state: ChoiceState):
        """(K, A) bool, the receivers' available actions (a layout's base env only)."""
        return self.env.avail_actions(state.env)

    def params(self, mode: str = "paper", case: int | None = None, omega: float | None = None,
               sharing: bool = True, cases: Sequence[int] | None = None) -> ChoiceParams:
        """One run's params from its description (the bandit untrained, epsilon 1); `cases`
        (indices into the layout's cases, mode "learn" only) restricts the senders' choice."""
        arms = self.num_arms
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if (mode == "fixed") != (case is not None):
            raise ValueError(f"a case is given with mode 'fixed' and only then (mode {mode!r}, "
                             f"case {case!r})")
        if case is not None and not 0 <= case < arms:
            raise ValueError(f"case must index the layout's cases (0..{arms - 1}), got {case}")
        if omega is not None and not 0.0 <= omega <= 1.0:
            raise ValueError(f"omega must lie in [0, 1], got {omega}")
        if cases is not None:
            if mode != "learn":
                raise ValueError(f"cases restrict a learning sender only (mode {mode!r})")
            if not cases or not all(0 <= k < arms for k in cases):
                raise ValueError(f"cases must be a non-empty list of indices into the layout's "
                                 f"cases (0..{arms - 1}), got {cases}")
        allowed = (np.ones(arms, bool) if cases is None
                   else np.isin(np.arange(arms), list(cases)))
        return ChoiceParams(
            env=self.env.default_params.replace(sharing=jnp.asarray(bool(sharing))),
            mode=jnp.asarray(MODES.index(mode), jnp.int32),
            case=jnp.asarray(0 if case is None else case, jnp.int32),
            omega=jnp.asarray(0.0 if omega is None else omega, jnp.float32),
            sender=bandit.init(arms, self.context_dim).params,
            epsilon=jnp.asarray(1.0, jnp.float32), allowed=jnp.asarray(allowed))

    def run_params(self, run: dict[str, Any]) -> ChoiceParams:
        """The params of a `train.experiment` run: {"sharing", "mode", "case", "omega"}, and
        "cases" (the allowed cases' labels) where the senders are restricted."""
        return self.params(mode=run["mode"], case=run.get("case"), omega=run.get("omega"),
                           sharing=run["sharing"], cases=allowed_cases(run, self.labels))

    # ------------------------------------------------------------------ the choice
    def choose(self, key: jax.Array, context: jax.Array, params: ChoiceParams) -> jax.Array:
        """() int32 the case the senders pick for this context (by `params.mode`)."""
        learn_key, paper_key = jax.random.split(key)
        learned = bandit.choose(learn_key, params.sender, context, params.omega, params.epsilon,
                                params.allowed)
        paper = jax.random.choice(paper_key, self.num_arms,
                                  p=jnp.asarray(self.case_probabilities, jnp.float32))
        return jnp.select([params.mode == LEARN, params.mode == PAPER],
                          [learned, paper.astype(jnp.int32)], params.case)

    def reset(self, key: jax.Array, params: ChoiceParams):
        """A jittered start (from `key`, as the base env's `reset_case`), the senders' choice
        from its context, and that case's start. Returns (obs, ChoiceState)."""
        _, start = self.env.reset_case(key, 0, params.env)  # the humans: the key's only
        context = self.context_of(start)
        case = self.choose(jax.random.fold_in(key, SENDER_STREAM), context, params)
        return self.reset_case(key, case, params, context)

    def reset_case(self, key: jax.Array, case, params: ChoiceParams,
                   context: jax.Array | None = None):
        """The base env's `reset_case(key, case, params.env)` as this env's (obs, ChoiceState)."""
        obs, state = self.env.reset_case(key, case, params.env)
        context = self.context_of(state) if context is None else context
        return obs, ChoiceState(env=state, case=jnp.asarray(case, jnp.int32), context=context)

    def step(self, key: jax.Array, state: ChoiceState, action, params: ChoiceParams):
        """One policy step with auto-reset to a new choice (gymnax API; see the module
        docstring for the `info` it adds)."""
        transition = self.env.transition(state.env, action)
        reset_obs, reset_state = self.reset(key, params)
        obs, env_state, reward, terminated, truncated, info = self.env.auto_reset(
            transition, (reset_obs, reset_state.env))
        done = info["done"]
        crashed = transition[1].vehicles.crashed
        info = dict(info, episode_case=state.case, episode_context=state.context,
                    episode_sender_crashed=jnp.any(crashed[self._senders]))
        state = ChoiceState(env=env_state,
                            case=jnp.where(done, reset_state.case, state.case),
                            context=jnp.where(done, reset_state.context, state.context))
        return obs, state, reward, terminated, truncated, info
