#!/usr/bin/env python3
"""PyTorch's side of bench/state-entropy: B-Pref's `compute_state_entropy` (agent/sac.py),
the unsupervised phase's intrinsic reward, as B-Pref writes it: the distances from a batch to
every stored state in chunks of 500 (`torch.norm` of the differences), `kthvalue(k + 1)`.
Args: batch n obs k iters threads. Prints the median ms per call."""
import sys
import time

import torch


def compute_state_entropy(obs, full_obs, k):
    batch_size = 500
    with torch.no_grad():
        dists = []
        for idx in range(len(full_obs) // batch_size + 1):
            start = idx * batch_size
            end = (idx + 1) * batch_size
            dist = torch.norm(obs[:, None, :] - full_obs[None, start:end, :], dim=-1, p=2)
            dists.append(dist)
        dists = torch.cat(dists, dim=1)
        knn_dists = torch.kthvalue(dists, k=k + 1, dim=1).values
    return knn_dists.unsqueeze(1)


def main(batch, n, obs, k, iters, threads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    full = torch.randn(n, obs)
    batches = [full[torch.randint(n, (batch,))] for _ in range(8)]
    for b in batches[:2]:
        compute_state_entropy(b, full, k)
    times = []
    for i in range(iters):
        t = time.perf_counter()
        compute_state_entropy(batches[i % 8], full, k)
        times.append(time.perf_counter() - t)
    print(sorted(times)[len(times) // 2] * 1e3)


if __name__ == "__main__":
    a = sys.argv[1:]
    main(int(a[0]), int(a[1]), int(a[2]), int(a[3]), int(a[4]), int(a[5]))
