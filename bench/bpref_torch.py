"""PyTorch networks as B-Pref's code builds them (utils.mlp, weight_init, DiagGaussianActor,
DoubleQCritic), shared by the Python sides of bench/nn and bench/sac_update."""
import math

import torch
import torch.nn as nn
import torch.nn.functional as F


def mlp(i, h, o, depth):
    layers = [nn.Linear(i, h), nn.ReLU()]
    for _ in range(depth - 1):
        layers += [nn.Linear(h, h), nn.ReLU()]
    layers.append(nn.Linear(h, o))
    return nn.Sequential(*layers)


def init(m):
    if isinstance(m, nn.Linear):
        nn.init.orthogonal_(m.weight.data)
        m.bias.data.fill_(0.0)


class Actor(nn.Module):
    def __init__(s, o, a, h, d):
        super().__init__()
        s.trunk = mlp(o, h, 2 * a, d)
        s.apply(init)

    def sample(s, obs):
        mu, log_std = s.trunk(obs).chunk(2, dim=-1)
        log_std = -5 + 0.5 * 7 * (torch.tanh(log_std) + 1)
        std = log_std.exp()
        eps = torch.randn_like(mu)
        x = mu + std * eps
        lp = (-0.5 * eps * eps - log_std - 0.5 * math.log(2 * math.pi)) - 2 * (math.log(2) - x - F.softplus(-2 * x))
        return torch.tanh(x), lp.sum(-1, keepdim=True)


class Critic(nn.Module):
    def __init__(s, o, a, h, d):
        super().__init__()
        s.Q1, s.Q2 = mlp(o + a, h, 1, d), mlp(o + a, h, 1, d)
        s.apply(init)

    def forward(s, obs, act):
        x = torch.cat([obs, act], -1)
        return s.Q1(x), s.Q2(x)
