#!/usr/bin/env python3
"""PyTorch's side of bench/per-step: the two forward passes B-Pref runs on every env step,
as B-Pref writes them. `act`: `agent/sac.py`'s `SACAgent.act(obs, sample=True)` under
`utils.eval_mode` (a `FloatTensor` of the observation, `DiagGaussianActor` from
`agent/actor.py`: the trunk, the log-std squashed into its bounds, a `SquashedNormal`'s
`sample()`, the clamp, `to_np`). `r_hat`: `reward_model.py`'s `RewardModel.r_hat` on one
concat(obs, action) row (every member's `gen_net` — Linear + LeakyReLU × 3, Linear, tanh —
through `torch.from_numpy(x).float()`, `.detach().cpu().numpy()`, then `np.mean`).
The trunk is `bpref_torch.mlp` and the reward net `reward_epoch.gen_net` (B-Pref's own import
pulls in gym and dmc2gym); the actor's `SquashedNormal` is written here, as `act` samples it.
Args: obs act hidden iters threads. Prints one JSON line per workload."""
import json
import sys

import numpy as np
import torch
from torch import distributions as pyd
from torch import nn

from bpref_torch import mlp
from nn import timed  # bench/nn.py (torch's nn is `nn` here)
from reward_epoch import gen_net


class SquashedNormal(pyd.transformed_distribution.TransformedDistribution):
    def __init__(self, loc, scale):
        self.loc, self.scale = loc, scale
        self.base_dist = pyd.Normal(loc, scale)
        super().__init__(self.base_dist, [pyd.transforms.TanhTransform(cache_size=1)])


class DiagGaussianActor(nn.Module):
    def __init__(self, obs_dim, action_dim, hidden_dim, hidden_depth, log_std_bounds):
        super().__init__()
        self.log_std_bounds = log_std_bounds
        self.trunk = mlp(obs_dim, hidden_dim, 2 * action_dim, hidden_depth)

    def forward(self, obs):
        mu, log_std = self.trunk(obs).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        lo, hi = self.log_std_bounds
        log_std = lo + 0.5 * (hi - lo) * (log_std + 1)
        return SquashedNormal(mu, log_std.exp())


def act(actor, obs):
    # SACAgent.act(obs, sample=True), under utils.eval_mode(agent) as train_PEBBLE.py calls it.
    obs = torch.FloatTensor(obs)
    obs = obs.unsqueeze(0)
    dist = actor(obs)
    action = dist.sample()
    action = action.clamp(-1.0, 1.0)
    assert action.ndim == 2 and action.shape[0] == 1
    return action[0].cpu().detach().numpy()  # utils.to_np


def r_hat(ensemble, x):
    r_hats = []
    for member in ensemble:
        r_hats.append(member(torch.from_numpy(x).float()).detach().cpu().numpy())
    return np.mean(np.array(r_hats))


def main(obs_dim, act_dim, hidden, iters, threads):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    actor = DiagGaussianActor(obs_dim, act_dim, hidden, 2, (-5.0, 2.0)).eval()
    ensemble = [nn.Sequential(*gen_net(obs_dim + act_dim)) for _ in range(3)]
    obs = np.random.randn(obs_dim).astype(np.float32)
    x = np.random.randn(obs_dim + act_dim).astype(np.float32)
    # Neither runs under no_grad in B-Pref (train_PEBBLE.py: eval_mode only; r_hat detaches).
    print(json.dumps({"workload": "act", "ms": timed(lambda: act(actor, obs), 20, iters)}))
    print(json.dumps({"workload": "r_hat", "ms": timed(lambda: r_hat(ensemble, x), 20, iters)}))


if __name__ == "__main__":
    a = sys.argv[1:]
    main(int(a[0]), int(a[1]), int(a[2]), int(a[3]), int(a[4]))
