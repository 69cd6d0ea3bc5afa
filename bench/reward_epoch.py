#!/usr/bin/env python3
"""PyTorch's side of bench/reward-epoch: one epoch of reward-ensemble training written as
B-Pref's `RewardModel.train_reward` (reward_model.py) writes it: every member its own
permutation of the dataset, minibatch by minibatch the members' cross-entropy losses summed
into one Adam step, the pairs gathered from numpy buffers per member and minibatch.
arch=base: B-Pref's gen_net on concat(s, a) (3 × Linear(256) + LeakyReLU, Linear(1), tanh);
arch=saf: the SAF net reed's REED runs (s and a each through Linear + LeakyReLU first).
Args: obs act arch(base|saf) state_embed action_embed pairs segment batch epochs threads.
Prints the median ms per epoch."""
import sys
import time

import numpy as np
import torch
import torch.nn as nn


def gen_net(in_size, h=256, n_layers=3):
    net = []
    for _ in range(n_layers):
        net += [nn.Linear(in_size, h), nn.LeakyReLU()]
        in_size = h
    return net + [nn.Linear(in_size, 1), nn.Tanh()]


class Saf(nn.Module):
    def __init__(s, obs, act, se, ae):
        super().__init__()
        s.obs = obs
        s.state_encoder = nn.Sequential(nn.Linear(obs, se), nn.LeakyReLU())
        s.action_encoder = nn.Sequential(nn.Linear(act, ae), nn.LeakyReLU())
        s.trunk = nn.Sequential(*gen_net(se + ae))

    def forward(s, x):
        return s.trunk(torch.cat([s.state_encoder(x[..., : s.obs]), s.action_encoder(x[..., s.obs :])], -1))


def main(obs, act, arch, se, ae, pairs, segment, batch, epochs, threads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    np.random.seed(0)
    de = 3
    ensemble = [nn.Sequential(*gen_net(obs + act)) if arch == "base" else Saf(obs, act, se, ae) for _ in range(de)]
    params = [p for m in ensemble for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=3e-4)
    ce = nn.CrossEntropyLoss()
    seg1 = np.random.randn(pairs, segment, obs + act).astype(np.float32)
    seg2 = np.random.randn(pairs, segment, obs + act).astype(np.float32)
    label = np.random.randint(0, 2, size=(pairs, 1))

    def epoch():
        order = [np.random.permutation(pairs) for _ in range(de)]
        for start in range(0, pairs, batch):
            opt.zero_grad()
            loss = 0.0
            for m in range(de):
                idx = order[m][start : start + batch]
                labels = torch.from_numpy(label[idx].flatten()).long()
                r1 = ensemble[m](torch.from_numpy(seg1[idx]).float()).sum(axis=1)
                r2 = ensemble[m](torch.from_numpy(seg2[idx]).float()).sum(axis=1)
                r_hat = torch.cat([r1, r2], axis=-1)
                curr = ce(r_hat, labels)
                loss += curr
                curr.item()
                _, predicted = torch.max(r_hat.data, 1)
                (predicted == labels).sum().item()
            loss.backward()
            opt.step()

    for _ in range(2):
        epoch()
    ts = []
    for _ in range(epochs):
        t = time.perf_counter()
        epoch()
        ts.append(time.perf_counter() - t)
    print(f"{np.median(ts) * 1e3:.4f}")


if __name__ == "__main__":
    a = sys.argv[1:]
    main(int(a[0]), int(a[1]), a[2], int(a[3]), int(a[4]), int(a[5]), int(a[6]), int(a[7]), int(a[8]), int(a[9]))
