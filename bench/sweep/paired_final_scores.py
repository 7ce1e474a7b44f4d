#!/usr/bin/env python3
"""Two stages of one sweep against each other, seed by seed: the difference of their final
scores on a game (each stage's stage-end evaluation, the mean of its episodes), as the mean
over seeds with a percentile-bootstrap 95% interval (10,000 resamples, seed 0). `uga results`
holds every transfer against scratch; this holds one transfer against another, e.g. a
curriculum's encoder against one game's.

    python3 bench/sweep/paired_final_scores.py SWEEP_DIR GAME STAGE_A STAGE_B

Prints A - B, its interval and on how many seeds A is ahead. Reads SWEEP_DIR/runs/*/episodes.jsonl.
"""
import glob
import json
import random
import sys

if len(sys.argv) != 5:
    sys.exit(__doc__.strip().splitlines()[-3].strip())
sweep, game, a, b = sys.argv[1:]


def final_scores(log):
    """Each stage's stage-end evaluation mean of `game` in one run's log."""
    episodes = {}
    with open(log) as f:
        for line in f:
            r = json.loads(line)
            if r["kind"] == "eval" and r.get("stage_end") and r["game"] == game:
                episodes.setdefault(r["stage"], []).append(r["raw_return"])
    return {stage: sum(v) / len(v) for stage, v in episodes.items()}


diffs = []
for log in sorted(glob.glob(f"{sweep}/runs/*/episodes.jsonl")):
    scores = final_scores(log)
    if a in scores and b in scores:
        diffs.append(scores[a] - scores[b])
if not diffs:
    sys.exit(f"no run of {sweep} has stage-end evaluations of {game} for both {a} and {b}")
rng = random.Random(0)
mean = sum(diffs) / len(diffs)
boots = sorted(sum(rng.choice(diffs) for _ in diffs) / len(diffs) for _ in range(10_000))
print(f"{a} - {b} on {game}: {mean:.1f} [{boots[249]:.1f}, {boots[9749]:.1f}], "
      f"{sum(d > 0 for d in diffs)} of {len(diffs)} seeds ahead")
