"""Every bad input is a one-line error naming the field, the value's rule (and the value):
`--set FIELD=VALUE` over every field of every learner's config, `--seeds`, the CLIs' options
(`train.dqn`, `train.reproduce`: exit code 2 before anything is compiled), the adapters'
actions, seeds and flags (gymnasium, PettingZoo, JaxMARL-style) and the `Layout` fields.

Property tests (hypothesis) draw bad values per field from the field's type and rule; good
values must round-trip. Fast: few examples per property, the envs built once per module, no
training, and at most one reset and step compiled per adapter.
"""

from __future__ import annotations

import dataclasses
import json
import math
import string

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxmerge import scenario as sc
from jaxmerge.gym_adapter import IntentMergeGymEnv, IntentMergeVectorEnv
from jaxmerge.inputs import JAX_SEED_LIMIT, NUM_ACTIONS, check_actions
from jaxmerge.layout import LAYOUTS, MAX_VEHICLES, PAPER, Layout, Sender, Start, layout_named
from train import agents, dqn, reproduce
from train.agents.config_base import Range, field_types
from train.agents.intent_choice.config import IntentChoiceConfig

FEW = settings(max_examples=25, deadline=None, database=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


def one_line(error: BaseException) -> str:
    message = str(error)
    assert message and "\n" not in message, message
    return message


# ------------------------------------------------------------------ the learners' configs
CONFIGS = {"pqn": agents.preset("pqn"), "fast": agents.preset("fast"),
           "mapqn": agents.preset("mapqn"), "intent_choice": IntentChoiceConfig()}


def settable_fields():
    """(config label, --set name, FieldType, rule) for every field, the nested receiver's
    fields as "receiver.<name>"."""
    out = []
    for label, config in CONFIGS.items():
        for name, kind in field_types(type(config)).items():
            if name in config.NESTED:
                nested = getattr(config, name)
                out += [(label, f"{name}.{inner}", inner_kind, nested.RULES.get(inner))
                        for inner, inner_kind in field_types(type(nested)).items()]
            else:
                out.append((label, name, kind, config.RULES.get(name)))
    return out


FIELDS = settable_fields()
FIELD_IDS = [f"{label}:{name}" for label, name, *_ in FIELDS]


def _not_json(text: str) -> bool:
    """Text that `parse_setting` keeps as a bare string."""
    try:
        json.loads(text)
    except ValueError:
        return True
    return False


WORDS = st.text(st.characters(codec="ascii", categories=("L", "N", "P")), min_size=1,
                max_size=8).filter(_not_json)


def as_text(value) -> str:
    """The command-line text of a value: a bare word, or its JSON."""
    return value if isinstance(value, str) else json.dumps(value)


def apply(label: str, name: str, value):
    """`config_from_args`' path: `parse_setting`, then the config's `with_settings`."""
    return CONFIGS[label].with_settings([dqn.parse_setting(f"{name}={as_text(value)}")])


def numbers(kind: type) -> st.SearchStrategy:
    return st.integers(-10**6, 10**6) if kind is int else st.floats(-1e6, 1e6)


def bad_values(kind, rule) -> st.SearchStrategy:
    """Values of the wrong type, or outside the rule, for a field of `FieldType` `kind`."""
    scalar = kind.scalar
    if scalar is bool:
        wrong = st.one_of(st.integers(), st.floats(allow_nan=True),
                          WORDS.filter(lambda w: w.lower() not in ("true", "false")))
    elif scalar is int:
        wrong = st.one_of(st.booleans(), WORDS, st.floats(allow_nan=True).filter(
            lambda x: not (math.isfinite(x) and x.is_integer())))
    elif scalar is float:
        wrong = st.one_of(st.booleans(), WORDS, st.sampled_from([math.nan, math.inf, -math.inf]))
    else:  # str
        wrong = st.one_of(st.integers(), st.floats(), st.booleans())
    if isinstance(rule, Range):
        wrong = st.one_of(wrong, numbers(scalar).filter(lambda x: x not in rule))
    elif rule is not None:
        wrong = st.one_of(wrong, WORDS.filter(lambda w: w not in rule))
    if not kind.optional:
        wrong = st.one_of(wrong, st.none())
    if kind.many:  # not a list, an empty one, or a list with one bad entry
        entry = good_scalars(dataclasses.replace(kind, many=False, optional=False), rule)
        bad_entry = wrong.filter(lambda v: v is not None)
        wrong = st.one_of(st.none(), st.just([]), bad_entry, entry,
                          st.tuples(st.lists(entry, max_size=2), bad_entry).map(
                              lambda pair: [*pair[0], pair[1]]))
    return wrong


def good_scalars(kind, rule) -> st.SearchStrategy:
    scalar = kind.scalar
    if scalar is bool:
        return st.one_of(st.booleans(), st.sampled_from(["True", "FALSE", "true"]))
    if rule is not None and not isinstance(rule, Range):
        return st.sampled_from(sorted(rule))
    if scalar is str:
        return WORDS
    low = 0 if rule is None or rule.low is None else rule.low
    high = low + 64 if rule is None or rule.high is None else rule.high
    if scalar is int:
        return st.integers(int(low), int(high)).filter(lambda x: x in (rule or Range()))
    return st.floats(low, high).filter(lambda x: x in (rule or Range()))


def good_values(kind, rule) -> st.SearchStrategy:
    values = good_scalars(dataclasses.replace(kind, many=False, optional=False), rule)
    if kind.many:
        values = st.lists(values, min_size=1, max_size=3)
    return st.one_of(values, st.none()) if kind.optional else values


@pytest.mark.parametrize("label, name, kind, rule", FIELDS, ids=FIELD_IDS)
@FEW
@given(data=st.data())
def test_set_refuses_bad_values_in_one_line_naming_the_field(label, name, kind, rule, data):
    value = data.draw(bad_values(kind, rule))
    with pytest.raises(ValueError) as error:
        apply(label, name, value)
    message = one_line(error.value)
    assert message.startswith(f"--set {name}="), message
    assert f"{name}" in message.split(": ", 1)[1], message


@pytest.mark.parametrize("label, name, kind, rule", FIELDS, ids=FIELD_IDS)
@FEW
@given(data=st.data())
def test_set_takes_good_values_and_they_round_trip(label, name, kind, rule, data):
    value = data.draw(good_values(kind, rule))
    try:
        config = apply(label, name, value)
    except ValueError as error:  # only a check across fields may refuse a good value
        message = one_line(error)
        assert message.startswith(f"--set {name}=") and f"{name} must" not in message, message
        return
    got = config
    for part in name.split("."):
        got = getattr(got, part)
    want = (value.lower() == "true" if isinstance(value, str) and kind.scalar is bool
            else tuple(value) if isinstance(value, list) else value)
    assert got == want and type(got) is type(want)
    assert agents.config_from_dict(json.loads(config.to_json())) == config
    assert config.preset == (value if name == "preset" else "custom")


@pytest.mark.parametrize("label", CONFIGS)
def test_every_number_field_has_a_range(label):
    config = CONFIGS[label]
    for name, kind in field_types(type(config)).items():
        if kind.scalar in (int, float):
            assert isinstance(config.RULES.get(name), Range), f"{label}.{name} has no Range"


def test_set_messages_say_the_rule():
    config = CONFIGS["pqn"]
    cases = {"layer_norm=maybe": "--set layer_norm=maybe: layer_norm must be a bool (true or "
                                 "false)",
             "learning_rate=abc": "--set learning_rate=abc: learning_rate must be a finite "
                                  "number > 0",
             "n_envs=2.5": "--set n_envs=2.5: n_envs must be an int >= 1",
             "gamma=NaN": "--set gamma=NaN: gamma must be a finite number in [0, 1]",
             "lam=1.5": "--set lam=1.5: lam must lie in [0, 1]",
             "hidden_sizes=[64, 0]": "--set hidden_sizes=[64, 0]: hidden_sizes[1] must be >= 1",
             "gama=0.9": "--set gama=0.9: pqn has no field 'gama'; did you mean 'gamma'?"}
    for text, message in cases.items():
        with pytest.raises(ValueError) as error:
            config.with_settings([dqn.parse_setting(text)])
        assert one_line(error.value) == message
    nested = IntentChoiceConfig().with_settings([dqn.parse_setting("receiver.gamma=0.9")])
    assert nested.receiver.gamma == 0.9 and nested.receiver.preset == "custom"
    with pytest.raises(ValueError, match=r"^--set receiver.gamma=2: receiver.gamma must lie"):
        IntentChoiceConfig().with_settings([dqn.parse_setting("receiver.gamma=2")])


@FEW
@given(st.text(st.characters(codec="ascii"), max_size=12).filter(lambda t: "=" not in t))
def test_parse_setting_needs_field_equals_value(text):
    with pytest.raises(dqn.argparse.ArgumentTypeError) as error:
        dqn.parse_setting(text)
    assert "FIELD=VALUE" in one_line(error.value)


# ------------------------------------------------------------------ --seeds
@FEW
@given(st.lists(st.integers(0, JAX_SEED_LIMIT - 1), min_size=1, max_size=6, unique=True))
def test_seed_lists_round_trip(seeds):
    text = ",".join(map(str, seeds)) + ","  # the comma: "7," is a list, "7" a count
    assert dqn.parse_seeds(text) == tuple(seeds)


@FEW
@given(st.lists(st.integers(0, 99), max_size=3),
       st.one_of(st.integers(max_value=-1), st.integers(min_value=JAX_SEED_LIMIT)))
def test_seeds_out_of_jax_range_are_refused(good, bad):
    text = ",".join(map(str, [*good, bad]))
    with pytest.raises(dqn.argparse.ArgumentTypeError) as error:
        dqn.parse_seeds(text)
    assert "seed" in one_line(error.value)


@pytest.mark.parametrize("text", ["2**63", str(2**63), "0", "-3", "1.5", "", "a-b", "5-3",
                                  "0,0", f"0-{JAX_SEED_LIMIT}", str(10**12), "0x10"])
def test_bad_seed_texts_are_one_line_errors(text):
    with pytest.raises(dqn.argparse.ArgumentTypeError) as error:
        dqn.parse_seeds(text)
    assert "seed" in one_line(error.value)


def test_the_seed_limit_is_where_jax_keys_repeat():
    """Without x64, `jax.random.key` keeps 32 bits: 2**32 would train seed 0 again."""
    data = [np.asarray(jax.random.key_data(jax.random.key(seed))) for seed in (0, 2**32, 1)]
    np.testing.assert_array_equal(data[0], data[1])
    assert not np.array_equal(data[0], data[2])


# ------------------------------------------------------------------ the CLIs
@pytest.fixture(scope="module")
def no_training():
    """The CLIs' training and evaluation entry points fail the test if reached."""
    def refuse(*args, **kwargs):
        raise AssertionError("a bad option reached training")

    with pytest.MonkeyPatch.context() as patch:
        for module in (dqn, reproduce):
            for name in ("run_experiment", "run_layout", "evaluate_trained"):
                if hasattr(module, name):
                    patch.setattr(module, name, refuse)
        yield


def run_cli(main, argv, capsys) -> str:
    """Run a CLI's `main`; check exit code 2 and one `error:` line (no traceback); the line."""
    capsys.readouterr()
    try:
        code = main(argv)
    except SystemExit as exit:  # argparse's refusal: usage, then "prog: error: ..."
        code = exit.code
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err and lines, err
    assert [line for line in lines if "error:" in line] == lines[-1:], err
    return lines[-1]


BAD_OPTIONS = [
    (["--n-envs", "0"], "--n-envs: needs an int >= 1, got 0"),
    (["--n-envs", "abc"], "needs an int >= 1, got 'abc'"),
    (["--n-envs", "2.5"], "needs an int >= 1"),
    (["--total-steps", "-1"], "--total-steps"),
    (["--eval-starts", "-1"], "--eval-starts: needs an int >= 0"),
    (["--reference-seeds", "some"], "needs 'all' or an int >= 1"),
    (["--seeds", "2**63"], "--seeds takes a count"),
    (["--seeds", str(2**63)], "--seeds: '9223372036854775808' is 9223372036854775808 seeds; "
                              "one command trains at most 10000"),
    (["--seeds", f"1,{2**32}"], "--seeds: seed 4294967296 is out of range: seeds are ints in "
                                "0..4294967295 (jax.random.key keeps 32 bits of a seed)"),
    (["--seeds", "0,0"], "distinct"),
    (["--preset", "rainbow"], "--preset"),
    (["--set", "layer_norm"], "--set takes FIELD=VALUE"),
    (["--set", "layer_norm=maybe"], "layer_norm must be a bool (true or false)"),
    (["--set", "learning_rate=abc"], "learning_rate must be a finite number > 0"),
    (["--set", "n_envs=2.5"], "n_envs must be an int >= 1"),
    (["--set", "gama=0.9"], "has no field 'gama'"),
    (["--set", "minibatches=3"], "must divide"),
    (["--preset", "fast", "--set", "tau=0"], "tau must lie in (0, 1]"),
    (["--layout", "nowhere"], "is not a layout"),
    (["--layout", "two_by_two", "--set", "layout=dense"], "give the layout as --layout"),
    (["--layout", "two_by_two", "--set", "mixer=qmix"], "mixer must be one of"),
    (["--mixer", "qmix"], "--mixer"),
]


@pytest.mark.parametrize("argv, message", BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
@pytest.mark.parametrize("main", [dqn.main, reproduce.main], ids=["dqn", "reproduce"])
def test_cli_refuses_bad_options_in_one_line(main, argv, message, capsys, tmp_path, no_training):
    line = run_cli(main, [*argv, "--out", str(tmp_path)], capsys)
    assert message in line, line


@FEW
@given(option=st.sampled_from(["--n-envs", "--total-steps", "--eval-starts", "--seeds"]),
       text=st.one_of(st.text(string.ascii_letters, min_size=1, max_size=6),
                      st.floats(allow_nan=True).filter(lambda x: not x.is_integer()).map(str),
                      st.integers(max_value=-1).map(str)))
def test_cli_int_options_refuse_junk(option, text, capsys, tmp_path, no_training):
    line = run_cli(dqn.main, [option, text, "--out", str(tmp_path)], capsys)
    assert option in line, line


# ------------------------------------------------------------------ adapters: actions
BAD_ACTIONS = st.one_of(  # as one env's or one agent's action (the vector env's: not (2,) ints)
    st.integers().filter(lambda a: not 0 <= a < NUM_ACTIONS),
    st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.none(), WORDS,
    st.lists(st.integers(0, NUM_ACTIONS - 1), min_size=3, max_size=4),
    st.sampled_from([np.float32(1.0), np.bool_(True), np.int64(7), np.array([1])]))
GOOD_ACTIONS = st.one_of(
    st.integers(0, NUM_ACTIONS - 1),
    st.tuples(st.sampled_from([np.int8, np.uint8, np.int32, np.int64]),
              st.integers(0, NUM_ACTIONS - 1)).map(lambda pair: pair[0](pair[1])))


@FEW
@given(GOOD_ACTIONS)
def test_integer_actions_in_range_are_taken(action):
    assert int(check_actions(action)) == int(action)


@pytest.fixture(scope="module")
def gym_env():
    env = IntentMergeGymEnv()
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def vector_env():
    env = IntentMergeVectorEnv(num_envs=2)
    env.reset(seed=0)
    return env


@pytest.fixture(scope="module")
def parallel_env():
    pytest.importorskip("pettingzoo")
    from jaxmerge.pettingzoo_env import MultiAgentMergeParallelEnv

    env = MultiAgentMergeParallelEnv("two_by_two")
    env.reset(seed=0)
    return env


@FEW
@given(BAD_ACTIONS)
def test_gym_env_refuses_bad_actions(gym_env, action):
    with pytest.raises(ValueError) as error:
        gym_env.step(action)
    assert one_line(error.value).startswith("action must be an integer meta-action in 0..4")


@FEW
@given(st.one_of(BAD_ACTIONS, st.integers(0, 4).map(lambda a: np.full(2, a, np.float64)),
                 st.integers(5, 99).map(lambda a: np.array([0, a]))))
def test_vector_env_refuses_bad_actions(vector_env, actions):
    with pytest.raises(ValueError) as error:
        vector_env.step(actions)
    assert one_line(error.value).startswith("actions must be an integer array of shape (2,)")


@FEW
@given(BAD_ACTIONS, st.sampled_from(["receiver_0", "receiver_1"]))
def test_pettingzoo_refuses_bad_actions_naming_the_agent(parallel_env, action, agent):
    actions = {a: 1 for a in parallel_env.agents} | {agent: action}
    with pytest.raises(ValueError) as error:
        parallel_env.step(actions)
    assert one_line(error.value).startswith(f"actions[{agent!r}] must be an integer meta-action")


def test_pettingzoo_refuses_missing_unknown_and_non_dict_actions(parallel_env):
    for actions, message in (({"receiver_0": 1}, "no action for live agent 'receiver_1'"),
                             ({"receiver_0": 1, "receiver_1": 1, "receiver_9": 1},
                              "'receiver_9' is not a live agent"),
                             ([1, 1], "must be a dict")):
        with pytest.raises(ValueError) as error:
            parallel_env.step(actions)
        assert message in one_line(error.value)


def test_gym_env_refuses_a_step_after_the_episode_ended():
    env = IntentMergeGymEnv(scenario=sc.Scenario.nominal("IDLE"))
    env.reset()
    for _ in range(sc.MAX_EPISODE_STEPS):
        *_, terminated, truncated, _ = env.step(sc.ACTION_ID["IDLE"])
        if terminated or truncated:
            break
    assert terminated or truncated
    with pytest.raises(RuntimeError, match=r"episode has ended .*call reset\(\)"):
        env.step(sc.ACTION_ID["IDLE"])
    env.reset()
    env.step(sc.ACTION_ID["IDLE"])  # a new episode steps again


def test_jaxmarl_checks_actions_on_the_host_and_their_agents_and_dtype_when_traced():
    from jaxmerge.jaxmarl_env import MergeMARL

    env = MergeMARL("two_by_two")
    good = {a: np.array([1, 3]) for a in env.agents}
    assert {a: v.tolist() for a, v in env.check_actions(good).items()} == {
        a: [1, 3] for a in env.agents}
    with pytest.raises(ValueError) as error:
        env.check_actions(good | {"receiver_1": np.array([1, 7])})
    assert "actions['receiver_1'][1] = 7" in one_line(error.value)
    key = jax.random.key(0)
    _, state = jax.eval_shape(env.reset, key)  # traced: nothing compiled
    for actions, message in (({"receiver_0": 1}, "one action per agent"),
                             ({a: 1.0 for a in env.agents}, "must be integer meta-actions")):
        with pytest.raises(ValueError) as error:
            jax.eval_shape(env.step, key, state, actions)
        assert message in one_line(error.value)


# ------------------------------------------------------------------ adapters: seeds, flags
BAD_SEEDS = st.one_of(st.integers(max_value=-1), st.booleans(), st.floats(), WORDS,
                      st.just([1]))


@FEW
@given(BAD_SEEDS)
def test_gym_envs_refuse_bad_seeds(gym_env, vector_env, seed):
    for env in (gym_env, vector_env):
        with pytest.raises(ValueError) as error:
            env.reset(seed=seed)
        assert one_line(error.value).startswith("seed must be None or an int >= 0")


@FEW
@given(st.one_of(BAD_SEEDS, st.integers(min_value=JAX_SEED_LIMIT)))
def test_pettingzoo_refuses_seeds_outside_jax_keys(parallel_env, seed):
    with pytest.raises(ValueError) as error:
        parallel_env.reset(seed=seed)
    assert one_line(error.value).startswith(
        f"seed must be None or an int in 0..{JAX_SEED_LIMIT - 1}")


def test_good_seeds_are_taken(gym_env, parallel_env):
    for seed in (0, np.int64(7), 2**70):  # numpy's SeedSequence takes any size
        gym_env.reset(seed=seed)
    parallel_env.reset(seed=np.uint32(JAX_SEED_LIMIT - 1))
    parallel_env.reset(seed=None)


def test_adapters_refuse_unknown_layouts_and_non_bool_flags():
    from jaxmerge.jaxmarl_env import MergeMARL
    from jaxmerge.pettingzoo_env import MultiAgentMergeParallelEnv

    for make in (MultiAgentMergeParallelEnv, MergeMARL):
        with pytest.raises(ValueError) as error:
            make("nowhere")
        assert "two_by_two" in one_line(error.value) and "'nowhere'" in str(error.value)
        with pytest.raises(ValueError, match="sharing must be a bool"):
            make("two_by_two", sharing="no")
    for make in (IntentMergeGymEnv, lambda sharing: IntentMergeVectorEnv(2, sharing)):
        with pytest.raises(ValueError, match="sharing must be a bool"):
            make(sharing="no")


# ------------------------------------------------------------------ layouts
NOT_NUMBERS = st.one_of(st.booleans(), WORDS, st.none(),
                        st.sampled_from([math.nan, math.inf, -math.inf]))


@FEW
@given(st.sampled_from(["s", "speed", "s_jitter", "speed_jitter"]), NOT_NUMBERS)
def test_start_fields_must_be_finite_numbers(field, value):
    fields = {"lane": "a-b-0", "s": 50.0, "speed": 25.0} | {field: value}
    with pytest.raises(ValueError) as error:
        Start(**fields)
    assert one_line(error.value).startswith(field)


@FEW
@given(st.sampled_from(["s_jitter", "speed_jitter"]),
       st.floats(max_value=-1e-9, allow_infinity=False))  # -inf: "must be finite" first
def test_jitters_are_half_widths(field, value):
    with pytest.raises(ValueError, match=f"^{field} must be >= 0"):
        Start("a-b-0", 50.0, 25.0, **{field: value})


@FEW
@given(st.one_of(st.integers(max_value=0), st.integers(min_value=MAX_VEHICLES + 2),
                 st.booleans(), st.floats(), WORDS))
def test_observed_vehicles_is_a_row_count(rows):
    with pytest.raises(ValueError) as error:
        dataclasses.replace(PAPER, observed_vehicles=rows)
    assert one_line(error.value).startswith("observed_vehicles must be an int in 1..")


@FEW
@given(st.sampled_from(["receiver_target_speeds", "sender_target_speeds"]),
       st.one_of(st.lists(st.floats(0, 40), max_size=1),
                 st.lists(st.floats(0, 40), min_size=2, max_size=4).filter(
                     lambda v: any(b <= a for a, b in zip(v, v[1:], strict=False))),
                 st.just([20.0, 45.0]), st.just([-5.0, 20.0]),
                 st.lists(NOT_NUMBERS, min_size=1, max_size=2), NOT_NUMBERS))
def test_target_speeds_increase_within_the_speed_limit(field, speeds):
    with pytest.raises(ValueError) as error:
        dataclasses.replace(PAPER, **{field: speeds})
    assert one_line(error.value).startswith(field)


@FEW
@given(st.integers(MAX_VEHICLES + 1, 300))
def test_vehicle_count_is_bounded(count):
    humans = (Start("a-b-0", 5.0, 30.0),) * (count - PAPER.num_controlled)
    with pytest.raises(ValueError) as error:
        dataclasses.replace(PAPER, humans=humans)
    assert f"{count} vehicles" in one_line(error.value) and f"at most {MAX_VEHICLES}" in str(
        error.value)


def test_bad_layout_fields_name_the_field():
    sender = Sender(*sc.AV2_START)
    cases = [
        ({"name": ""}, "name must be"), ({"name": 5}, "name must be"),
        ({"humans": 5}, "humans: give a tuple"), ({"humans": (sender,)}, "humans[0]"),
        ({"receivers": (sender,)}, "receivers[0]"),
    ]
    for changes, message in cases:
        with pytest.raises(ValueError) as error:
            dataclasses.replace(PAPER, **changes)
        assert one_line(error.value).startswith(message)
    for kwargs, message in (({"intent": 5}, "intent must be"), ({"intent": "FASTER",
                                                                 "trigger": "far"}, "trigger")):
        with pytest.raises(ValueError) as error:
            Sender(*sc.AV2_START, **kwargs)
        assert one_line(error.value).startswith(message)
    assert Layout("mine", PAPER.receivers, (), PAPER.humans).num_vehicles == 5


def test_layout_names_are_checked():
    assert layout_named("dense") is LAYOUTS["dense"] and layout_named(PAPER) is PAPER
    for name in ("nowhere", 5, None):
        with pytest.raises(ValueError) as error:
            layout_named(name)
        assert ", ".join(LAYOUTS) in one_line(error.value)


# The retired commands (`train.moved`) and the commands that replace them.
RETIRED = {"train.layout_yardstick": "python -m train.yardstick --layout",
           "train.layout_experiment": "python -m train.reproduce --layout paper two_by_two"}


@pytest.mark.parametrize("module, pointer", RETIRED.items())
def test_retired_commands_point_to_their_replacement(module, pointer):
    import runpy
    import sys

    with pytest.raises(ImportError) as error:
        __import__(module)
    assert pointer in one_line(error.value)
    sys.modules.pop(module, None)
    with pytest.raises(SystemExit) as exit_:
        runpy.run_module(module, run_name="__main__")
    assert exit_.value.code == 2
