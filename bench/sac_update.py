#!/usr/bin/env python3
"""PyTorch's side of bench/sac_update: one full SAC update (critic, actor, temperature, target)
written as B-Pref's agent/sac.py writes it, at the given shapes. Prints the median ms."""
import math
import sys
import time

import torch
import torch.nn.functional as F

from bpref_torch import Actor, Critic


def main(obs_dim, act_dim, hidden, batch, iters, threads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    actor, critic, target = Actor(obs_dim, act_dim, hidden, 2), Critic(obs_dim, act_dim, hidden, 2), Critic(obs_dim, act_dim, hidden, 2)
    target.load_state_dict(critic.state_dict())
    log_alpha = torch.tensor(math.log(0.1), requires_grad=True)
    a_opt = torch.optim.Adam(actor.parameters(), lr=5e-4, betas=(0.9, 0.999))
    c_opt = torch.optim.Adam(critic.parameters(), lr=5e-4, betas=(0.9, 0.999))
    al_opt = torch.optim.Adam([log_alpha], lr=1e-4, betas=(0.9, 0.999))
    obs, nobs = torch.randn(batch, obs_dim), torch.randn(batch, obs_dim)
    act, rew, nd = torch.rand(batch, act_dim) * 2 - 1, torch.rand(batch, 1), torch.ones(batch, 1)

    def update(step):
        with torch.no_grad():
            na, lp = actor.sample(nobs)
            q1, q2 = target(nobs, na)
            y = rew + nd * 0.99 * (torch.min(q1, q2) - log_alpha.exp() * lp)
        c1, c2 = critic(obs, act)
        loss = F.mse_loss(c1, y) + F.mse_loss(c2, y)
        c_opt.zero_grad(); loss.backward(); c_opt.step()
        a, lp = actor.sample(obs)
        q1, q2 = critic(obs, a)
        alpha = log_alpha.exp()
        aloss = (alpha.detach() * lp - torch.min(q1, q2)).mean()
        a_opt.zero_grad(); aloss.backward(); a_opt.step()
        alloss = (alpha * (-lp - (-act_dim)).detach()).mean()
        al_opt.zero_grad(); alloss.backward(); al_opt.step()
        if step % 2 == 0:
            with torch.no_grad():
                for p, tp in zip(critic.parameters(), target.parameters()):
                    tp.data.copy_(0.005 * p.data + 0.995 * tp.data)

    for s in range(3):
        update(s)
    times = []
    for s in range(iters):
        t = time.perf_counter()
        update(s + 1)
        times.append(time.perf_counter() - t)
    times.sort()
    print(f"{times[len(times) // 2] * 1e3:.3f}")


if __name__ == "__main__":
    main(*[int(x) for x in sys.argv[1:7]])
