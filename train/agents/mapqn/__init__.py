"""The multi-agent PQN: one Q-network shared by a layout's receivers, masked epsilon-greedy,
independent or VDN Q(lambda) targets (`config`, `losses`, `train`), and its greedy evaluation
on every senders' case (`evaluate`). docs/multi_agent_learning.md."""
