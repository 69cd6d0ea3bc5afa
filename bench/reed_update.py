#!/usr/bin/env python3
"""PyTorch's side of bench/reed-update: REED's SPR update (the paper's build_spr_network and
spr_forward; 3 members, losses summed, one optimiser step) on random (s, a, s') batches.
Args: obs act state_embed action_embed hidden layers batch steps comparison_dim
objective(simsiam|contrastive) optimizer(sgd|adam) lr threads. Prints the median ms per step.
The projector is the bottleneck state_embed -> comparison_dim (the paper's text and Table 8)."""
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Spr(nn.Module):
    def __init__(s, obs, act, se, ae, hidden, layers, cu):
        super().__init__()
        s.state_encoder = nn.Sequential(nn.Linear(obs, se), nn.LeakyReLU(1e-2))
        s.action_encoder = nn.Sequential(nn.Linear(act, ae), nn.LeakyReLU(1e-2))
        trunk, w = [], se + ae
        for _ in range(layers):
            trunk += [nn.Linear(w, hidden), nn.LeakyReLU(1e-2)]
            w = hidden
        s.state_action_encoder = nn.Sequential(*trunk)
        s.next_state_predictor = nn.Linear(hidden, se)
        s.next_state_projector = nn.Linear(se, cu)
        s.consistency_predictor = nn.Linear(cu, cu)

    def forward(s, st, a, st2):
        z = s.state_action_encoder(torch.cat([s.state_encoder(st), s.action_encoder(a)], -1))
        p = s.consistency_predictor(s.next_state_projector(s.next_state_predictor(z)))
        with torch.no_grad():
            y = s.next_state_projector(s.state_encoder(st2))
        return p, y


def nt_xent(p, y, tau):
    b = p.shape[0]
    z = F.normalize(torch.cat([p, y]), dim=1)
    sim = z @ z.t() / tau
    sim = sim.masked_fill(torch.eye(2 * b, dtype=torch.bool), float("-inf"))
    target = torch.cat([torch.arange(b, 2 * b), torch.arange(b)])
    return F.cross_entropy(sim, target)


def main(obs, act, se, ae, hidden, layers, batch, steps, cu, objective, optimizer, lr, threads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    nets = [Spr(obs, act, se, ae, hidden, layers, cu) for _ in range(3)]
    params = [p for n in nets for p in n.parameters()]
    opt = torch.optim.SGD(params, lr=lr) if optimizer == "sgd" else torch.optim.Adam(params, lr=lr)
    data = [(torch.randn(batch, obs), torch.rand(batch, act) * 2 - 1, torch.randn(batch, obs)) for _ in range(16)]

    def step(i):
        s, a, s2 = data[i % 16]
        losses = []
        for n in nets:
            p, y = n(s, a, s2)
            losses.append(-F.cosine_similarity(p, y, dim=1).mean() if objective == "simsiam" else nt_xent(p, y, 0.5))
        loss = torch.stack(losses).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()

    for i in range(20):
        step(i)
    ts = []
    for i in range(steps):
        t = time.perf_counter()
        step(i)
        ts.append(time.perf_counter() - t)
    ts.sort()
    print(f"{ts[len(ts) // 2] * 1e3:.4f}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(*[int(x) for x in a[:9]], a[9], a[10], float(a[11]), int(a[12]))
