#!/usr/bin/env python3
"""PyTorch's side of bench/nn: the learner's four workloads, same shapes as bench/src/nn.rs.
Prints one JSON line {"workload", "ms"} each (median)."""
import json
import sys
import time

import torch
import torch.nn.functional as F

from bpref_torch import mlp


def timed(f, warmup, iters):
    for _ in range(warmup):
        f()
    ts = []
    for _ in range(iters):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    ts.sort()
    return ts[len(ts) // 2] * 1e3


def train_step(nets, rows, inp, iters):
    params = [p for n in nets for p in n.parameters()]
    opt = torch.optim.Adam(params, lr=3e-4)
    x, y = torch.randn(rows, inp), torch.randn(rows, 1)

    def step():
        loss = sum(F.mse_loss(n(x), y) for n in nets)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return timed(step, 3, iters)


def main(iters):
    torch.manual_seed(0)
    out = {
        "critic-1024": train_step([mlp(30, 1024, 1, 2)], 512, 30, iters),
        "critic-256": train_step([mlp(30, 256, 1, 2)], 512, 30, iters),
        "reward-ensemble": train_step([mlp(30, 256, 1, 3) for _ in range(3)], 12800, 30, max(5, iters // 4)),
    }
    policy = mlp(24, 1024, 24, 2)
    obs = torch.randn(1, 24)

    def act():
        with torch.no_grad():
            mu, _ = policy(obs).chunk(2, dim=-1)
            return torch.tanh(mu)
    out["policy-1row"] = timed(act, 20, iters * 10)
    for k, v in out.items():
        print(json.dumps({"workload": k, "ms": v}), flush=True)


if __name__ == "__main__":
    torch.set_num_threads(int(sys.argv[2]))
    main(int(sys.argv[1]))
