"""The sender's choice: a linear contextual bandit over the intent cases, fit by discounted
ridge regression, with epsilon-greedy exploration.

An *arm* is one of the `NUM_ARMS` = 10 intent cases of `jaxmerge.scenario.CASES` (an intent
with its trigger position). The *context* is what the sender observes of an episode's
initial configuration (`train.agents.intent_choice.env.context_of`: the humans' jittered
starts, (CONTEXT_DIM,) = (8,) values in [-1, 1]); its features are phi = [context, 1] (9,).

The model predicts, per arm a, the two returns of the episode the arm starts, linearly:

    [sender's return, receiver's return] ~ phi^T W_a,   W_a (9, 2)      (reward units)

and the sender's objective of arm a is their weighted sum with its omega in [0, 1]:

    Q(phi, a) = phi^T W_a [1, omega]^T    (own return + omega x the merging car's).

Predicting the two returns apart (rather than the objective) costs nothing (least squares is
linear in its targets, so the same fit of G = sender + omega receiver would give the same Q)
and says what the sender expects each choice to do to each car.

Fit (per arm, disjoint LinUCB's model, Li et al. 2010, "A contextual-bandit approach to
personalized news article recommendation"; with exponential forgetting, Russac et al. 2019,
"Weighted linear bandits for non-stationary environments"): after every iteration of the
joint loop, with the (context, arm, returns) of the episodes that finished in it,

    A_a <- forgetting A_a + sum_e [a_e = a] phi_e phi_e^T        (9, 9)
    B_a <- forgetting B_a + sum_e [a_e = a] phi_e y_e^T          (9, 2), y_e the two returns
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
the first `exploration_fraction` of the iterations (an explored arm is uniform over the 10);
greedy: argmax_a Q(phi, a), ties to the lowest index. A run may restrict the sender to some
arms (`allowed`, e.g. one trigger per intent): it explores and chooses among them only.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from jaxmerge import scenario as sc

NUM_ARMS = len(sc.CASES)
CONTEXT_DIM = 2 * sc.NUM_HUMANS  # each human's start offset and speed offset
NUM_FEATURES = CONTEXT_DIM + 1  # phi = [context, 1]
TARGETS = ("sender_return", "receiver_return")
BIAS_RIDGE_SHARE = 1e-3


@flax.struct.dataclass
class BanditParams:
    """The policy the env reads: weights (NUM_ARMS, NUM_FEATURES, 2), W_a of every arm
    (column 0 predicts the sender's return, column 1 the receiver's; reward units)."""

    weights: jax.Array


@flax.struct.dataclass
class BanditState:
    """The regression's sufficient statistics, discounted, and the fit they give.

    Attributes:
        gram: (NUM_ARMS, NUM_FEATURES, NUM_FEATURES) A_a.
        moment: (NUM_ARMS, NUM_FEATURES, 2) B_a.
        count: (NUM_ARMS,) discounted number of episodes per arm (for reports).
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
    """phi = [context, 1]: (..., CONTEXT_DIM) -> (..., NUM_FEATURES)."""
    return jnp.concatenate([context, jnp.ones(context.shape[:-1] + (1,), context.dtype)], -1)


def init() -> BanditState:
    """No data: every arm predicts 0 for both returns."""
    return BanditState(
        gram=jnp.zeros((NUM_ARMS, NUM_FEATURES, NUM_FEATURES), jnp.float32),
        moment=jnp.zeros((NUM_ARMS, NUM_FEATURES, len(TARGETS)), jnp.float32),
        count=jnp.zeros((NUM_ARMS,), jnp.float32),
        params=BanditParams(jnp.zeros((NUM_ARMS, NUM_FEATURES, len(TARGETS)), jnp.float32)))


def predict(params: BanditParams, context: jax.Array) -> jax.Array:
    """(..., NUM_ARMS, 2) predicted [sender's, receiver's] return of every arm."""
    return jnp.einsum("...f,afk->...ak", features(context), params.weights)


def values(params: BanditParams, context: jax.Array, omega: jax.Array) -> jax.Array:
    """(..., NUM_ARMS) Q(phi, a): predicted sender's return + omega x receiver's."""
    predicted = predict(params, context)
    return predicted[..., 0] + jnp.asarray(omega)[..., None] * predicted[..., 1]


def all_arms() -> jax.Array:
    """(NUM_ARMS,) bool, every arm allowed."""
    return jnp.ones((NUM_ARMS,), bool)


def greedy(params: BanditParams, context: jax.Array, omega: jax.Array,
           allowed: jax.Array | None = None) -> jax.Array:
    """(...) int32 argmax_a Q(phi, a) over the `allowed` arms ((NUM_ARMS,) bool, default
    all; ties: the lowest case index)."""
    q = values(params, context, omega)
    if allowed is not None:
        q = jnp.where(allowed, q, -jnp.inf)
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def choose(key: jax.Array, params: BanditParams, context: jax.Array, omega: jax.Array,
           epsilon: jax.Array, allowed: jax.Array | None = None) -> jax.Array:
    """() int32 epsilon-greedy arm for one context (CONTEXT_DIM,), among the `allowed` arms
    ((NUM_ARMS,) bool, default all; an explored arm is uniform over them)."""
    allowed = all_arms() if allowed is None else allowed
    coin_key, arm_key = jax.random.split(key)
    explore = jax.random.uniform(coin_key) < epsilon
    # All arms: `randint`, the draw of the runs recorded before arms could be restricted.
    random_arm = jnp.where(
        allowed.all(), jax.random.randint(arm_key, (), 0, NUM_ARMS, jnp.int32),
        jax.random.choice(arm_key, NUM_ARMS, p=allowed / allowed.sum()).astype(jnp.int32))
    return jnp.where(explore, random_arm, greedy(params, context, omega, allowed))


def epsilon(t: jax.Array, hyper: BanditHyper) -> jax.Array:
    """() the exploration rate at iteration t (linear, then constant)."""
    progress = t / (hyper.num_iterations.astype(jnp.float32) * hyper.exploration_fraction)
    return jnp.where(progress >= 1.0, hyper.epsilon_final,
                     hyper.epsilon_initial
                     + progress * (hyper.epsilon_final - hyper.epsilon_initial))


def solve(gram: jax.Array, moment: jax.Array, ridge: jax.Array) -> BanditParams:
    """W_a = (A_a + ridge D)^-1 B_a for every arm."""
    penalty = jnp.ones((NUM_FEATURES,), jnp.float32).at[-1].set(BIAS_RIDGE_SHARE)
    regularised = gram + ridge * jnp.diag(penalty)
    return BanditParams(jnp.linalg.solve(regularised, moment))


def update(state: BanditState, context: jax.Array, arm: jax.Array, target: jax.Array,
           weight: jax.Array, hyper: BanditHyper) -> BanditState:
    """One iteration's data folded in (see the module docstring).

    Args:
        context: (E, CONTEXT_DIM) the episodes' contexts.
        arm: (E,) int the arms they were started with.
        target: (E, 2) their [sender's, receiver's] returns.
        weight: (E,) 1 for an episode to learn from, 0 for none (e.g. no episode ended in
            that slot of the rollout, or learning is off).
    """
    phi = features(context.astype(jnp.float32))
    assigned = jax.nn.one_hot(arm, NUM_ARMS, dtype=jnp.float32) * weight[:, None]  # (E, A)
    gram = hyper.forgetting * state.gram + jnp.einsum("ea,ef,eg->afg", assigned, phi, phi)
    moment = hyper.forgetting * state.moment + jnp.einsum("ea,ef,ek->afk", assigned, phi,
                                                          target.astype(jnp.float32))
    count = hyper.forgetting * state.count + assigned.sum(0)
    return BanditState(gram=gram, moment=moment, count=count,
                       params=solve(gram, moment, hyper.ridge))
