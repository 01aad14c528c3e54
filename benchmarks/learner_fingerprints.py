"""Fingerprints of seeded learner runs (T, episodes, first success, status, successes, hashes of path, history
and Q table): identical output before and after a refactor means identical behaviour.

    PYTHONPATH=.:plugins/topto-qlearning python benchmarks/learner_fingerprints.py > after.txt
"""
import hashlib
import os
import sys
import time

os.environ.setdefault("TOPTO_DISABLE_PLUGIN_AUTOLOAD", "1")
import numpy as np

from topto.core.constraints import KinematicConstraints
from topto.core.problem import build_problem
from topto.learners.dp import DPLearner
from topto.learners.sarsa import SarsaLearner
from topto.learners.topto_sarsa import ToptoSarsaLearner
from topto.learners.topto_sarsa_plus import ToptoSarsaPlusLearner
from topto.paths.cartesian import cosine, line
from topto.robots import PAPER_ACCELERATION
from topto.robots.robot import load_robot
from topto_qlearning.learner import QLearner


def h(a):
    return hashlib.sha1(np.ascontiguousarray(a).tobytes()).hexdigest()[:12]

def fig(tag, r):
    st = r.state
    q = None
    if st is not None:
        q = getattr(st, "blk", None)
        if q is None:
            q = getattr(st, "q", None)
        if q is None:
            q = getattr(st, "top", None)
    print(f"{tag:52s} T={r.T!r} ep={r.episodes} first={r.first_success_episode} status={r.status} "
          f"succ={r.successes} stall={r.stall_resets} path={h(r.path)} hist={h(r.history)} "
          f"Q={h(q) if q is not None else '-'}", flush=True)

robot = load_robot("topto6")

GRIDS = {"line": (line, 120, 150), "cosine": (cosine, 160, 150)}
t0 = time.perf_counter()
for case, (make, n, m) in GRIDS.items():
    problem = build_problem(KinematicConstraints(make(robot), robot.velocity, PAPER_ACCELERATION), n, m)
    learners = [("dp", lambda: DPLearner()), ("topto-sarsa-plus", lambda: ToptoSarsaPlusLearner())]
    for seed in (0, 1, 2):
        learners += [
            (f"topto-sarsa seed={seed}", lambda s=seed: ToptoSarsaLearner(seed=s, max_episodes=60_000)),
            (f"sarsa seed={seed}", lambda s=seed: SarsaLearner(seed=s, max_episodes=30_000)),
            (f"q-learning seed={seed}", lambda s=seed: QLearner(seed=s)),
            (f"q-learning eps=0.1 seed={seed}", lambda s=seed: QLearner(seed=s, epsilon=0.1)),
        ]
    learners += [("sarsa eps=0 seed=3", lambda: SarsaLearner(seed=3, epsilon=0.0, max_episodes=20_000)),
                 ("topto-sarsa eps=0 seed=3", lambda: ToptoSarsaLearner(seed=3, epsilon=0.0, max_episodes=20_000)),
                 ("topto-sarsa cap=500 seed=4", lambda: ToptoSarsaLearner(seed=4, max_episodes=500)),
                 ("q-learning init=zero eps=0.05 seed=5",
                  lambda: QLearner(seed=5, init="zero", epsilon=0.05, max_episodes=200_000)),
                 ("q-learning tol=0.02 seed=6", lambda: QLearner(seed=6, tolerance=0.02)),
                 ("topto-sarsa cap=6100 seed=0", lambda: ToptoSarsaLearner(seed=0, max_episodes=6100)),
                 ("topto-sarsa noguard seed=0",
                  lambda: ToptoSarsaLearner(seed=0, stall_guard=False, max_episodes=60_000)),
                 ("q-learning cap=3000 eps=0.1 seed=0", lambda: QLearner(seed=0, epsilon=0.1, max_episodes=3000)),
                 ("q-learning cap=300 eps=0.2 seed=7", lambda: QLearner(seed=7, epsilon=0.2, max_episodes=300))]
    for name, make_l in learners:
        learner = make_l()
        prog = []
        try:
            r = learner.learn(problem, progress=lambda d, t, prog=prog: prog.append(d))
        except Exception as e:
            print(f"{case} {name:45s} raised {type(e).__name__}: {e}")
            continue
        fig(f"{case} {name}", r)
        print(f"    progress={h(np.array(prog))} calls={len(prog)}")
        if name.startswith(("topto-sarsa seed=0", "sarsa seed=1", "q-learning seed=2", "q-learning eps=0.1 seed=0",
                            "topto-sarsa-plus")):
            marked = np.zeros(problem.grid.shape, bool)
            for c in np.linspace(n // 5, 4 * n // 5, 5).astype(int):
                marked[c, r.path[c]] = True
            try:
                rr = learner.learn(problem.with_marked(marked), state=r.state)
                fig(f"{case} {name} relearn", rr)
            except Exception as e:
                print(f"{case} {name} relearn raised {type(e).__name__}: {e}")
print(f"# wall {time.perf_counter() - t0:.1f} s", file=sys.stderr)
