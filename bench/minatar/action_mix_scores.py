#!/usr/bin/env python3
"""A MinAtar game's score under a policy that ignores the screen: each step an action of the
game's minimal set drawn with fixed shares (as `uga eval` reports an agent's), MinAtar's sticky
actions (0.1). If an agent scores no better than its own action shares drawn blindly, its score
says how often it presses each action, not what it sees.

    PYTHONPATH=.uga/python python3 bench/minatar/action_mix_scores.py GAME SHARE... [--episodes N]

SHAREs follow the minimal set's order (printed first; Freeway's is NOOP, UP, DOWN). Prints the
mean, standard deviation and 95% interval of the mean.
"""
import argparse
import logging
import math
import random
import statistics

logging.disable(logging.WARNING)
from minatar import Environment  # noqa: E402

# MinAtar's action letters in its own numbering, as ALE names them.
NAMES = ["NOOP", "LEFT", "UP", "RIGHT", "DOWN", "FIRE"]

parser = argparse.ArgumentParser()
parser.add_argument("game", help="MinAtar's name: asterix, breakout, freeway, seaquest, space_invaders")
parser.add_argument("shares", nargs="+", type=float)
parser.add_argument("--episodes", type=int, default=30)
args = parser.parse_args()

env = Environment(args.game)
env.seed(0)
rng = random.Random(0)
actions = env.minimal_action_set()
print("actions:", ", ".join(NAMES[a] for a in actions))
if len(args.shares) != len(actions) or any(not math.isfinite(s) or s < 0 for s in args.shares) or sum(args.shares) <= 0:
    parser.error(f"give {len(actions)} shares, finite, not negative, not all zero")
scores = []
for _ in range(args.episodes):
    env.reset()
    done, ret = False, 0.0
    while not done:
        r, done = env.act(rng.choices(actions, weights=args.shares)[0])
        ret += r
    scores.append(ret)
m, s = statistics.fmean(scores), statistics.stdev(scores)
h = 1.96 * s / math.sqrt(len(scores))
print(f"{args.game} {m:.2f} +- {s:.2f}  95% CI [{m - h:.2f}, {m + h:.2f}]  ({args.episodes} episodes)")
