"""The sender's choice: a linear contextual bandit over the intent cases, fit by discounted
ridge regression, with epsilon-greedy exploration.

An *arm* is one of the A senders' cases of the layout (`Layout.cases`: on the paper's,
`NUM_ARMS` = 10, the intent cases of `jaxmerge.scenario.CASES`, an intent with its trigger
position). The *context* is what the senders observe of an episode's initial configuration
(`train.agents.intent_choice.env.IntentChoice.context_of`: the humans' jittered starts, two
values in [-1, 1] per human; (CONTEXT_DIM,) = (8,) on the paper's layout); its features are
phi = [context, 1] (F = context + 1 values). The shapes are read from the arrays, so one
module serves every layout; `init` makes them.

The model predicts, per arm a, the two returns of the episode the arm starts, linearly:

    [senders' return, receivers' return] ~ phi^T W_a,   W_a (F, 2)      (reward units)

(each the mean over the layout's senders, and over its receivers: the paper's AV 2 and AV 1)

and the sender's objective of arm a is their weighted sum with its omega in [0, 1]:

    Q(phi, a) = phi^T W_a [1, omega]^T    (own return + omega x the merging car's).

Predicting the two returns apart (rather than the objective) costs nothing (least squares is
linear in its targets, so the same fit of G = sender + omega receiver would give the same Q)
and says what the sender expects each choice to do to each car.

Fit (per arm, disjoint LinUCB's model, Li et al. 2010, "A contextual-bandit approach to
personalized news article recommendation"; with exponential forgetting, Russac et al. 2019,
"Weighted linear bandits for non-stationary environments"): after every iteration of the
joint loop, with the (context, arm, returns) of the episodes that finished in it,

    A_a <- forgetting A_a + sum_e [a_e = a] phi_e phi_e^T        (F, F)
    B_a <- forgetting B_a + sum_e [a_e = a] phi_e y_e^T          (F, 2), y_e the two returns
    W_a = (A_a + ridge D)^-1 B_a,   D = diag(1, ..., 1, BIAS_RIDGE_SHARE)

i.e. the exact ridge regression of each arm's returns on its contexts, every episode weighted
by forgetting^(its age in iterations). Why this and not a gradient fit: it has no learning
rate, treats a rarely played arm exactly (its estimate is what its own episodes say, not a
few normalised gradient steps), and the forgetting lets the estimates follow the receiver,
which keeps learning while the sender chooses (the returns are not stationary). The ridge
regularises the context weights of arms with few recent episodes; the bias (the arm's mean
return) is penalised `BIAS_RIDGE_SHARE` as much, so that a little-played arm's mean is not
shrunk towards 0.

Exploration: epsilon-greedy, epsilon linear from `epsilon_initial` to `epsilon_final` over
the first `exploration_fraction` of the iterations (an explored arm is uniform over the A);
greedy: argmax_a Q(phi, a), ties to the lowest index. A run may restrict the sender to some
arms (`allowed`, e.g. one trigger per intent): it explores and chooses among them only.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from jaxmerge import scenario as sc

# The paper's layout's sizes (`init`'s defaults): its 10 cases, its 4 humans' two offsets.
NUM_ARMS = len(sc.CASES)
CONTEXT_DIM = 2 * sc.NUM_HUMANS  # each human's start offset and speed offset
NUM_FEATURES = CONTEXT_DIM + 1  # phi = [context, 1]
TARGETS = ("sender_return", "receiver_return")
BIAS_RIDGE_SHARE = 1e-3


@flax.struct.dataclass
class BanditParams:
    """The policy the env reads: weights (A, F, 2), W_a of every arm (column 0 predicts the
    senders' return, column 1 the receivers'; reward units)."""

    weights: jax.Array


@flax.struct.dataclass
class BanditState:
    """The regression's sufficient statistics, discounted, and the fit they give.

    Attributes:
        gram: (A, F, F) A_a.
        moment: (A, F, 2) B_a.
        count: (A,) discounted number of episodes per arm (for reports).
        params: W = the ridge solution of the statistics.
    """

    gram: jax.Array
    moment: jax.Array
    count: jax.Array
    params: BanditParams


@flax.struct.dataclass
class BanditHyper:
    """The bandit's numbers, traced (changing them does not re-compile)."""

    epsilon_initial: jax.Array
    epsilon_final: jax.Array
    exploration_fraction: jax.Array
    ridge: jax.Array
    forgetting: jax.Array
    num_iterations: jax.Array  # () int32, for the epsilon schedule


def features(context: jax.Array) -> jax.Array:
    """phi = [context, 1]: (..., context) -> (..., F = context + 1)."""
    return jnp.concatenate([context, jnp.ones(context.shape[:-1] + (1,), context.dtype)], -1)


def init(num_arms: int = NUM_ARMS, context_dim: int = CONTEXT_DIM) -> BanditState:
    """No data: every one of `num_arms` arms predicts 0 for both returns, from contexts of
    `context_dim` values (defaults: the paper's layout's)."""
    f = context_dim + 1
    return BanditState(
        gram=jnp.zeros((num_arms, f, f), jnp.float32),
        moment=jnp.zeros((num_arms, f, len(TARGETS)), jnp.float32),
        count=jnp.zeros((num_arms,), jnp.float32),
        params=BanditParams(jnp.zeros((num_arms, f, len(TARGETS)), jnp.float32)))


def predict(params: BanditParams, context: jax.Array) -> jax.Array:
    """(..., A, 2) predicted [senders', receivers'] return of every arm."""
    return jnp.einsum("...f,afk->...ak", features(context), params.weights)


def values(params: BanditParams, context: jax.Array, omega: jax.Array) -> jax.Array:
    """(..., A) Q(phi, a): predicted senders' return + omega x receivers'."""
    predicted = predict(params, context)
    return predicted[..., 0] + jnp.asarray(omega)[..., None] * predicted[..., 1]


def all_arms(num_arms: int = NUM_ARMS) -> jax.Array:
    """(num_arms,) bool, every arm allowed."""
    return jnp.ones((num_arms,), bool)


def greedy(params: BanditParams, context: jax.Array, omega: jax.Array,
           allowed: jax.Array | None = None) -> jax.Array:
    """(...) int32 argmax_a Q(phi, a) over the `allowed` arms ((A,) bool, default all; ties:
    the lowest case index)."""
    q = values(params, context, omega)
    if allowed is not None:
        q = jnp.where(allowed, q, -jnp.inf)
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def choose(key: jax.Array, params: BanditParams, context: jax.Array, omega: jax.Array,
           epsilon: jax.Array, allowed: jax.Array | None = None) -> jax.Array:
    """() int32 epsilon-greedy arm for one context, among the `allowed` arms ((A,) bool,
    default all; an explored arm is uniform over them)."""
    num_arms = params.weights.shape[0]
    allowed = all_arms(num_arms) if allowed is None else allowed
    coin_key, arm_key = jax.random.split(key)
    explore = jax.random.uniform(coin_key) < epsilon
    # All arms: `randint`, the draw of the runs recorded before arms could be restricted.
    random_arm = jnp.where(
        allowed.all(), jax.random.randint(arm_key, (), 0, num_arms, jnp.int32),
        jax.random.choice(arm_key, num_arms, p=allowed / allowed.sum()).astype(jnp.int32))
    return jnp.where(explore, random_arm, greedy(params, context, omega, allowed))


def epsilon(t: jax.Array, hyper: BanditHyper) -> jax.Array:
    """() the exploration rate at iteration t (linear, then constant)."""
    progress = t / (hyper.num_iterations.astype(jnp.float32) * hyper.exploration_fraction)
    return jnp.where(progress >= 1.0, hyper.epsilon_final,
                     hyper.epsilon_initial
                     + progress * (hyper.epsilon_final - hyper.epsilon_initial))


def solve(gram: jax.Array, moment: jax.Array, ridge: jax.Array) -> BanditParams:
    """W_a = (A_a + ridge D)^-1 B_a for every arm."""
    penalty = jnp.ones((gram.shape[-1],), jnp.float32).at[-1].set(BIAS_RIDGE_SHARE)
    regularised = gram + ridge * jnp.diag(penalty)
    return BanditParams(jnp.linalg.solve(regularised, moment))


def update(state: BanditState, context: jax.Array, arm: jax.Array, target: jax.Array,
           weight: jax.Array, hyper: BanditHyper) -> BanditState:
    """One iteration's data folded in (see the module docstring).

    Args:
        context: (E, context) the episodes' contexts.
        arm: (E,) int the arms they were started with.
        target: (E, 2) their [senders', receivers'] returns.
        weight: (E,) 1 for an episode to learn from, 0 for none (e.g. no episode ended in
            that slot of the rollout, or learning is off).
    """
    phi = features(context.astype(jnp.float32))
    assigned = jax.nn.one_hot(arm, state.count.shape[0], dtype=jnp.float32) * weight[:, None]
    gram = hyper.forgetting * state.gram + jnp.einsum("ea,ef,eg->afg", assigned, phi, phi)
    moment = hyper.forgetting * state.moment + jnp.einsum("ea,ef,ek->afk", assigned, phi,
                                                          target.astype(jnp.float32))
    count = hyper.forgetting * state.count + assigned.sum(0)
    return BanditState(gram=gram, moment=moment, count=count,
                       params=solve(gram, moment, hyper.ridge))
