#!/usr/bin/env python3
"""PyTorch's side of bench/reed-update: REED's SPR update (the paper's build_spr_network and
spr_forward; 3 members, losses summed, one optimiser step) on random (s, a, s') batches.
Args: obs act state_embed action_embed hidden layers batch steps comparison_dim
objective(simsiam|contrastive) optimizer(sgd|adam) lr threads heads(paper|official). Prints the
median ms per step. heads=paper: the projector is the bottleneck state_embed -> comparison_dim
and a linear head (the paper's text and Table 8); heads=official: apple/ml-reed's
StateActionSelfPredictiveRepresentationsNetwork (projector to comparison_dim; SimSiam's head
Linear(no bias) -> BatchNorm1d -> ReLU -> Linear through comparison_dim / 8; contrastive none).
Each member steps on its own batch, as ml-reed's per-member loaders give it."""
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Spr(nn.Module):
    def __init__(s, obs, act, se, ae, hidden, layers, cu, heads, objective):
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
        if heads == "paper":
            s.consistency_predictor = nn.Linear(cu, cu)
        elif objective == "simsiam":
            h = cu // 8 if cu > 16 else cu
            s.consistency_predictor = nn.Sequential(
                nn.Linear(cu, h, bias=False), nn.BatchNorm1d(h), nn.ReLU(inplace=True), nn.Linear(h, cu))
        else:
            s.consistency_predictor = nn.Identity()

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


def main(obs, act, se, ae, hidden, layers, batch, steps, cu, objective, optimizer, lr, threads, heads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    nets = [Spr(obs, act, se, ae, hidden, layers, cu, heads, objective) for _ in range(3)]
    params = [p for n in nets for p in n.parameters()]
    opt = torch.optim.SGD(params, lr=lr) if optimizer == "sgd" else torch.optim.Adam(params, lr=lr)
    data = [(torch.randn(3, batch, obs), torch.rand(3, batch, act) * 2 - 1, torch.randn(3, batch, obs))
            for _ in range(16)]

    def step(i):
        s, a, s2 = data[i % 16]
        losses = []
        for m, n in enumerate(nets):
            p, y = n(s[m], a[m], s2[m])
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
    main(*[int(x) for x in a[:9]], a[9], a[10], float(a[11]), int(a[12]), a[13] if len(a) > 13 else "paper")
