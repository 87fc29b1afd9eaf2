"""Search AV 1's start on the ramp and the humans' nominal starts with the reference simulator.

The constraints of docs/scenario.md (checked in full by `scripts/feasibility.py` and the tests):
1. with AV 1 kept on the ramp, AV 2 collides in under 1 % of jittered starts in every case;
2. the intent matters: the best open-loop receiver plan differs between intents, merging ahead
   of AV 2 when it slows down or leaves the lane, behind it when it speeds up or stays;
3. humans jittered +-5 m / +-1 m/s, so their nominal s stays >= 5 m from their lane's ends.

The reference costs tens of ms per policy step on a shared 2-core machine, so the search is
coarse and uses cheap stand-ins for the checks:
- (a) screen: every case from the nominal start and from the four jitter corners where every
  human is moved by (+-5 m, +-1 m/s) together (where a blind AV 2 meets a human soonest). It
  does not depend on AV 1's start (AV 1 stays on the ramp), so it is run once per humans.
- (b) on the four middle-trigger cases only (IDLE, LANE_LEFT@250, FASTER@220, SLOWER@190),
  with plans of `--speed-steps` speed actions. A candidate counts only if it passes the
  screen and every best plan merges as the paper's Figure 2 describes (`figure2_behaviour`:
  behind AV 2 under IDLE and FASTER, in front under SLOWER, alongside AV 2 at its lane change
  under LANE_LEFT, no crash); among those, the most pairs of intents whose best plans differ
  (`IntentValue.pair_regrets` > 0, out of 6) wins, then the larger `IntentValue.value` (the
  reward an open-loop receiver gains, in expectation over the intents, by knowing the intent).

Stages, each a greedy step over one-human moves (s +-25 m, or the other lane):
1. humans: the move with the fewest screen failures, until none fail (AV 1 does not matter);
2. AV 1's s over `--av1-grid`, with those humans;
3. humans: the best move for (b) among those passing the screen, for `--rounds` rounds;
4. AV 1's s again, with the chosen humans.
Every evaluated candidate is printed as one JSON line. The result is written into
`jaxmerge/scenario.py` by hand (with a comment), then verified with the full 200 starts by
`scripts/feasibility.py`.

The run behind `scenario.py` (provisional start: AV 1 at 70 m, humans (0, 70, 30), (0, 5, 29),
(1, 120, 30), (1, 5, 28)): stage 1 moved human 3 to 145 m (at 120 m, AV 2 at 35 m/s after
FASTER@190 / @220 rear-ends it in the (-5 m, -1 m/s) corner); stage 2 found 5 of 6 intent
pairs with different best plans at 35, 40, 45 m (value 0.18, 0.22, 0.29) and IDLE's best
merge ahead of AV 2 at 50 and 55 m: 45 m; no human move changed any best plan, so stage 3
stopped. LANE_LEFT@250 and SLOWER@190 share
their best plan (FASTER@1 FASTER@2 LANE_LEFT@9) at every AV 1 start tried. (That run tested
the merge side of LANE_LEFT as "ahead of AV 2" instead of "alongside at AV 2's lane change";
both hold, and the choice is the same.)

    python scripts/search_placements.py            # about an hour on the shared machine
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from jaxmerge import scenario as sc
from jaxmerge.planning import feasibility as fz

SEARCH_CASES = (("IDLE", None), ("LANE_LEFT", 250.0), ("FASTER", 220.0), ("SLOWER", 190.0))
CORNERS = ((0.0, 0.0), (-1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (1.0, -1.0))  # (ds, dv) / jitter


def corner(placement: fz.Placement, ds: float, dv: float) -> fz.Placement:
    """Every human moved by ds * 5 m and dv * 1 m/s (a corner of the jitter box)."""
    return fz.Placement(placement.av1_s, tuple(
        (lane, s + ds * sc.HUMAN_S_JITTER, v + dv * sc.HUMAN_SPEED_JITTER)
        for lane, s, v in placement.humans))


class Search:
    def __init__(self, speed_steps: int) -> None:
        self.plans = fz.receiver_plans(speed_steps)
        self.env = fz.new_env()
        self.screens: dict = {}
        self.records: dict = {}

    def screen(self, humans) -> list:
        """The (case, ds, dv) corners in which AV 2 collides (cached by humans). (The neighbour
        moves keep every nominal s >= 5 m from its lane's ends, so every corner is on a lane.)"""
        if humans not in self.screens:
            start = time.time()
            placement = fz.Placement(sc.AV1_START[1], humans)
            failures = [(case, ds, dv) for case in sc.CASES for ds, dv in CORNERS
                        if fz.sender_crashes(corner(placement, ds, dv).nominal(*case),
                                             self.env)]
            self.screens[humans] = failures
            print(json.dumps({
                "humans": [list(h) for h in humans],
                "screen_failures": [f"{fz.case_name(c)} at ({ds:+g},{dv:+g})"
                                    for c, ds, dv in failures],
                "seconds": round(time.time() - start, 1)}), flush=True)
        return self.screens[humans]

    def recheck(self, humans, failures: list) -> list:
        """Which of the given screen failures (of other humans) these humans still have."""
        placement = fz.Placement(sc.AV1_START[1], humans)
        return [(case, ds, dv) for case, ds, dv in failures
                if fz.sender_crashes(corner(placement, ds, dv).nominal(*case), self.env)]

    def evaluate(self, placement: fz.Placement) -> dict:
        """Check (b)'s stand-in figures for a placement that passes the screen (cached)."""
        if placement in self.records:
            return self.records[placement]
        start = time.time()
        record = {"av1_s": placement.av1_s, "humans": [list(h) for h in placement.humans]}
        if self.screen(placement.humans):
            record["feasible"] = False
        else:
            plans = self.plans
            table = fz.score_table(placement, plans, SEARCH_CASES)
            # One case per intent: per intent and per case are the same here.
            value = fz.intent_value(np.array([[o.score for o in row] for row in table]),
                                    SEARCH_CASES)
            best = [table[c][b] for c, b in enumerate(value.best)]
            pairs = value.pair_regrets()
            figure2 = all(fz.figure2_behaviour(c, o) for c, o in zip(SEARCH_CASES, best,
                                                                     strict=True))
            record.update(
                value=value.value, informed=value.informed, uninformed=value.uninformed,
                best={fz.case_name(c): [fz.describe_plan(plans[b], o.steps), o.score, o.lead,
                                        o.merge_step, o.sender_step]
                      for c, b, o in zip(SEARCH_CASES, value.best, best, strict=True)},
                common=fz.describe_plan(plans[value.common]),
                pair_regrets={"/".join(k): v for k, v in pairs.items()},
                distinct_pairs=sum(v > 0 for v in pairs.values()), figure2=figure2,
                feasible=figure2,
            )
            record["seconds"] = round(time.time() - start, 1)
            print(json.dumps(record), flush=True)
        self.records[placement] = record
        return record

    def score(self, placement: fz.Placement) -> tuple[float, float]:
        """Lexicographic: pairs of intents with different best plans, then the value."""
        record = self.evaluate(placement)
        return (record["distinct_pairs"], record["value"]) if record["feasible"] else (-1, -1e9)

    def grid_av1(self, humans, grid) -> fz.Placement:
        best = max((fz.Placement(s, humans) for s in grid), key=self.score)
        print(f"# AV 1 s = {best.av1_s:g}: {self.score(best)}", flush=True)
        return best


def neighbours(humans):
    """Humans one move away: one human's s +-25 m, or the other lane. (Speed moves of +-1 m/s
    are left out: the jitter already spans them.)"""
    for i, (lane, s, v) in enumerate(humans):
        other = sc.LANE_ID[("a", "b", 1 - sc.LANE_INDICES[lane][2])]
        for move in ((lane, s - 25.0, v), (lane, s + 25.0, v), (other, s, v)):
            length = sc.LANES[move[0]].length
            if sc.HUMAN_S_JITTER <= move[1] <= length - sc.HUMAN_S_JITTER:
                yield tuple(humans[:i]) + (move,) + tuple(humans[i + 1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--av1-grid", type=float, nargs="+", default=[35, 40, 45, 50, 55])
    parser.add_argument("--speed-steps", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    search = Search(args.speed_steps)

    humans = tuple(sc.HUMAN_STARTS)
    print("# stage 1: humans that pass the (a) screen", flush=True)
    for _ in range(4):
        failures = search.screen(humans)
        if not failures:
            break
        # A move must first fix the current failures (cheap), then pass the whole screen.
        fixes = [h for h in neighbours(humans) if not search.recheck(h, failures)]
        passing = [h for h in fixes if not search.screen(h)]
        humans = passing[0] if passing else min(fixes or neighbours(humans),
                                                key=lambda h: len(search.screen(h)))
    print("# stage 2: AV 1's s", flush=True)
    current = search.grid_av1(humans, args.av1_grid)
    for round_ in range(args.rounds):
        print(f"# stage 3, round {round_ + 1}: one human move for (b)", flush=True)
        moves = [fz.Placement(current.av1_s, h) for h in neighbours(current.humans)]
        best = max(moves, key=search.score)
        if search.score(best) <= search.score(current):
            print("# no move improves; stop", flush=True)
            break
        current = best
    print("# stage 4: AV 1's s, chosen humans", flush=True)
    current = search.grid_av1(current.humans, args.av1_grid)
    print("# chosen: " + json.dumps(search.evaluate(current)), flush=True)


if __name__ == "__main__":
    main()
