"""The sender chooses its intent (the paper's open question Q3), learned jointly
with the receiver.

- `env.py`: `IntentChoice`, `jaxmerge.IntentMerge` whose resets start the case the sender
  picks from the initial configuration (learned, the paper's random draw, or one fixed case),
  a traced input;
- `bandit.py`: the sender's choice, a linear contextual bandit over the 10 cases (discounted
  ridge regression of both cars' returns), epsilon-greedy;
- `config.py`: `IntentChoiceConfig`, the receiver's PQN config and the bandit's numbers;
- `train.py`: the joint loop (`Trainer`): a PQN iteration of the receiver, then a bandit
  update, one scan vmapped over runs;
- `evaluate.py`: the evaluation's episodes (every run on the same jittered starts, each with
  its sender's case) and the highway-env cross-check;
- `summary.py`: its figures over seeds (choices, returns and crash rates against the
  baselines with CIs, whether the best case depends on the start, the targets);
- `report.py`: the tables (`intent_choice.md`) and figures.

The CLI is `python -m train.intent_choice`.
"""
