"""What receivers can achieve with no learner: the planner, its information levels, and the
checks that a scenario is worth learning.

Modules, one concept each:

- `search`: the beam search over the receivers' joint actions at an information level
  ("case", "intent", "none"), for any layout (`Planner`, `search_starts`; `plan_each`: the
  case known, for any batch of states);
- `information`: which cases the receivers can tell apart at each step (`Schedule`);
- `starts`: the starts searched (`jittered_starts`, `start_states`);
- `replay`: the policies found, run again in the JAX simulator and in highway-env, and the
  open-loop floor;
- `feasibility`: sender safety and whether the receivers can merge.

The names most callers need are here: `from jaxmerge import planning; planning.Planner(...)`.
"""

from jaxmerge.planning.information import LEVELS, Group, Schedule, information_partition
from jaxmerge.planning.replay import (
    merged_crash_free,
    open_loop_guide,
    open_loop_scores,
    reference_replay,
    replay,
)
from jaxmerge.planning.search import (
    LEVEL_CONFIGS,
    REFINE_CONFIGS,
    Planner,
    SearchConfig,
    SearchResult,
    joint_actions,
    movers_arg,
    plan_each,
    search_starts,
)
from jaxmerge.planning.starts import case_episodes, jittered_starts, start_states

__all__ = [
    "LEVELS", "LEVEL_CONFIGS", "REFINE_CONFIGS", "Group", "Planner", "Schedule", "SearchConfig",
    "SearchResult", "case_episodes", "information_partition", "jittered_starts",
    "joint_actions", "merged_crash_free", "movers_arg", "open_loop_guide", "open_loop_scores",
    "plan_each", "reference_replay", "replay", "search_starts", "start_states",
]
