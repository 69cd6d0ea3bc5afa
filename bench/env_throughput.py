#!/usr/bin/env python3
"""dm_control's side of bench/env_throughput: control steps/s of `env.step` (which computes the
observation and the reward), resets excluded from the timing, the same protocol as the Rust
side. Prints one JSON line per task: {"task", "steps_per_s": [one per repeat]}."""
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
import numpy as np
from dm_control import suite

DOMAINS = {"walker-walk": ("walker", "walk"), "cheetah-run": ("cheetah", "run"),
           "quadruped-walk": ("quadruped", "walk")}


def measure(task, steps, repeats):
    domain, name = DOMAINS[task]
    env = suite.load(domain, name, task_kwargs={"random": 0})
    spec = env.action_spec()
    actions = np.random.RandomState(1).uniform(spec.minimum, spec.maximum, size=(steps, spec.shape[0]))
    rates = []
    for _ in range(repeats):
        env.reset()
        elapsed, done = 0.0, 0
        while done < steps:
            n = min(steps - done, 1000)  # one episode at most between resets
            t0 = time.perf_counter()
            for a in actions[done:done + n]:
                env.step(a)
            elapsed += time.perf_counter() - t0
            done += n
            env.reset()
        rates.append(steps / elapsed)
    return rates


if __name__ == "__main__":
    steps, repeats = int(sys.argv[1]), int(sys.argv[2])
    for task in sys.argv[3:]:
        print(json.dumps({"task": task, "steps_per_s": measure(task, steps, repeats)}), flush=True)
