#!/usr/bin/env python3
"""Generates the golden dm_control rollouts that `envs/tests/dmc_golden.rs` replays.

Run by hand, not by CI (it needs the Python anchors):

    deploy/setup.sh --python-anchors
    third_party/venv/bin/python scripts/make_dmc_golden.py

Writes envs/tests/golden/{walker-walk,cheetah-run,quadruped-walk,numpy_rng}.json. Floats are
written with repr, which round-trips every float64 exactly.

Per task, three kinds of rollout:
  * "reset": `suite.load(domain, task, task_kwargs={"random": seed})`, `reset()`, then random
    actions (scaled; a scale above 1 exercises clipping): checks the reset distribution
    (numpy's RandomState stream, cheetah's settling, quadruped's drop) and the stepping.
  * "next_reset": a second `reset()` of the same environment: the random stream continues.
  * "init": a physics state set the way `reed-actor rollout --init` sets it
    (`physics.reset_context()`, then qpos/qvel/act), then more actions.
"""
import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "disable")

import numpy as np
import mujoco
import dm_control
from dm_control import suite

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "envs", "tests", "golden")
TASKS = [  # (name, domain, task, steps per reset rollout)
    ("walker-walk", "walker", "walk", 300),
    ("cheetah-run", "cheetah", "run", 300),
    ("quadruped-walk", "quadruped", "walk", 150),
]
SEEDS_AND_SCALES = [(0, 1.0), (1, 0.5), (2, 1.5)]
INIT_STEPS = 100


def flat(obs):
    return np.concatenate([np.atleast_1d(v).ravel() for v in obs.values()]).tolist()


def state(physics):
    d = physics.data
    return {"qpos": d.qpos.tolist(), "qvel": d.qvel.tolist(), "act": d.act.tolist()}


def actions(spec, seed, scale, n):
    rng = np.random.RandomState(1000 + seed)
    return (rng.uniform(spec.minimum, spec.maximum, size=(n, spec.shape[0])) * scale).tolist()


def run(env, acts):
    obs, rewards = [], []
    for a in acts:
        ts = env.step(np.asarray(a))
        obs.append(flat(ts.observation))
        rewards.append(float(ts.reward))
    return obs, rewards


def task_fixture(name, domain, task, steps):
    rollouts = []
    for seed, scale in SEEDS_AND_SCALES:
        env = suite.load(domain, task, task_kwargs={"random": seed})
        ts = env.reset()
        init, obs0 = state(env.physics), flat(ts.observation)
        acts = actions(env.action_spec(), seed, scale, steps)
        obs, rewards = run(env, acts)
        rollouts.append({"kind": "reset", "seed": seed, "action_scale": scale, "init": init,
                         "obs0": obs0, "actions": acts, "obs": obs, "rewards": rewards})
        end_state = state(env.physics)

        if seed == 0:
            # The mid-episode state, restored the way --init restores it, then new actions.
            with env.physics.reset_context():
                env.physics.data.qpos[:] = end_state["qpos"]
                env.physics.data.qvel[:] = end_state["qvel"]
                env.physics.data.act[:] = end_state["act"]
            obs0 = flat(env.task.get_observation(env.physics))
            acts = actions(env.action_spec(), 100 + seed, 1.0, INIT_STEPS)
            obs, rewards = run(env, acts)
            rollouts.append({"kind": "init", "seed": seed, "action_scale": 1.0, "init": end_state,
                             "obs0": obs0, "actions": acts, "obs": obs, "rewards": rewards})

            ts = env.reset()
            rollouts.append({"kind": "next_reset", "seed": seed, "init": state(env.physics),
                             "obs0": flat(ts.observation)})
    m = env.physics.model
    return {
        "generator": f"dm_control {dm_control.__version__ if hasattr(dm_control, '__version__') else '1.0.50'}, "
                     f"mujoco {mujoco.__version__}, numpy {np.__version__}",
        "task": name,
        "model": {"nq": m.nq, "nv": m.nv, "na": m.na, "nu": m.nu, "nbody": m.nbody,
                  "ngeom": m.ngeom, "nsensor": m.nsensor, "nsite": m.nsite},
        "obs_dim": len(rollouts[0]["obs0"]),
        "action_low": env.action_spec().minimum.tolist(),
        "action_high": env.action_spec().maximum.tolist(),
        "rollouts": rollouts,
    }


def rng_fixture():
    cases = []
    for seed in [0, 1, 12345, 2**32 - 1]:
        r = np.random.RandomState(seed)
        cases.append({"seed": seed,
                      "random_sample": r.random_sample(7).tolist(),
                      "randn": r.randn(7).tolist(),
                      "uniform": r.uniform(-2.0, 3.0, 7).tolist(),
                      "randn_after": r.randn(3).tolist()})
    return {"generator": f"numpy {np.__version__}", "cases": cases}


def write(name, obj):
    path = os.path.join(OUT, name + ".json")
    with open(path, "w") as f:
        json.dump(obj, f, separators=(",", ":"))
        f.write("\n")
    print(f"wrote {os.path.relpath(path)} ({os.path.getsize(path) / 1e3:.0f} kB)", file=sys.stderr)


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    write("numpy_rng", rng_fixture())
    for name, domain, task, steps in TASKS:
        write(name, task_fixture(name, domain, task, steps))
