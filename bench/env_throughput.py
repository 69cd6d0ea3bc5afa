#!/usr/bin/env python3
"""The Python side of bench/env_throughput: control steps/s of `env.step` (which computes the
observation and the reward), resets excluded from the timing, the same protocol as the Rust
side: dm_control for the DMC tasks, metaworld 3.1.1 (`gym.make("Meta-World/MT1", ...)`, with
the MuJoCo 3.17.0 weld fix of scripts/make_metaworld_golden.py) for button-press and
sweep-into. Prints one JSON line per task: {"task", "steps_per_s": [one per repeat]}."""
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
import numpy as np
from dm_control import suite

DOMAINS = {"walker-walk": ("walker", "walk"), "cheetah-run": ("cheetah", "run"),
           "quadruped-walk": ("quadruped", "walk")}


METAWORLD = {"button-press": "button-press-v3", "sweep-into": "sweep-into-v3"}


def measure_metaworld(task, steps, repeats):
    import warnings
    warnings.filterwarnings("ignore")
    import gymnasium as gym
    import mujoco
    import metaworld  # noqa: F401
    import metaworld.sawyer_xyz_env as sawyer

    def reset_mocap_welds(self):
        for i in range(self.model.eq_data.shape[0]):
            if self.model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
                self.model.eq_data[i, :11] = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0])

    sawyer.SawyerMocapBase.reset_mocap_welds = reset_mocap_welds
    env = gym.make("Meta-World/MT1", env_name=METAWORLD[task], seed=0)
    actions = np.random.RandomState(1).uniform(-1.0, 1.0, size=(steps, 4)).astype(np.float32)
    rates = []
    for _ in range(repeats):
        env.reset()
        elapsed, done = 0.0, 0
        while done < steps:
            n = min(steps - done, 500)
            t0 = time.perf_counter()
            for a in actions[done:done + n]:
                env.step(a)
            elapsed += time.perf_counter() - t0
            done += n
            env.reset()
        rates.append(steps / elapsed)
    return rates


def measure(task, steps, repeats):
    if task in METAWORLD:
        return measure_metaworld(task, steps, repeats)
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
