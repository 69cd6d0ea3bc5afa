#!/usr/bin/env python3
"""A reed run's learned reward model in plain PyTorch.

Every run that learns a reward writes `runs/NAME/reward_model.safetensors`: the ensemble's
weights under PyTorch's names, and its architecture in the file's metadata. This builds the
same network as an `nn.Module`, loads the weights with `load_state_dict` (strict) and
predicts r̂(s, a), the members' mean, as the learner does. It reads the safetensors file
itself (a JSON header and raw little-endian tensors), so it needs only torch.

    python3 examples/reward_model.py runs/NAME/reward_model.safetensors     # prints the architecture

    import reward_model
    model = reward_model.load("runs/NAME/reward_model.safetensors")
    r = model(obs, act)          # [N, obs_dim], [N, act_dim] -> [N]
"""

import json
import struct
import sys

import torch
from torch import nn

DTYPES = {"F32": torch.float32, "F64": torch.float64, "BF16": torch.bfloat16, "U8": torch.uint8}


def read_safetensors(path):
    """(tensors by name, metadata) of a safetensors file."""
    with open(path, "rb") as f:
        data = f.read()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    meta = header.pop("__metadata__", {})
    body = data[8 + n:]
    tensors = {}
    for name, info in header.items():
        start, end = info["data_offsets"]
        t = torch.frombuffer(bytearray(body[start:end]), dtype=DTYPES[info["dtype"]])
        tensors[name] = t.reshape(info["shape"])
    return tensors, meta


class Member(nn.Module):
    """One member: [encoders ->] layers x (Linear + LeakyReLU) -> Linear(1) -> tanh."""

    def __init__(self, m):
        super().__init__()
        obs, act, hidden, layers = int(m["obs_dim"]), int(m["act_dim"]), int(m["hidden"]), int(m["layers"])
        se, ae = int(m["state_embed"]), int(m["action_embed"])
        if se > 0:
            self.state_encoder, self.action_encoder = nn.Linear(obs, se), nn.Linear(act, ae)
            width = se + ae
        else:
            self.state_encoder = self.action_encoder = None
            width = obs + act
        self.trunk = nn.ModuleList(nn.Linear(width if i == 0 else hidden, hidden) for i in range(layers))
        self.head = nn.Linear(hidden if layers else width, 1)

    def forward(self, obs, act):
        f = nn.functional.leaky_relu
        if self.state_encoder is not None:
            h = torch.cat([f(self.state_encoder(obs)), f(self.action_encoder(act))], -1)
        else:
            h = torch.cat([obs, act], -1)
        for layer in self.trunk:
            h = f(layer(h))
        return torch.tanh(self.head(h)).squeeze(-1)


class RewardEnsemble(nn.Module):
    def __init__(self, meta):
        super().__init__()
        self.meta = meta
        self.members = int(meta["members"])
        for i in range(self.members):
            setattr(self, f"member{i}", Member(meta))

    def forward(self, obs, act):
        return torch.stack([getattr(self, f"member{i}")(obs, act) for i in range(self.members)]).mean(0)


def load(path):
    tensors, meta = read_safetensors(path)
    if meta.get("format") != "reed reward ensemble":
        raise ValueError(f"{path} is not a reed reward model")
    model = RewardEnsemble(meta)
    model.load_state_dict(tensors, strict=True)
    return model.eval()


if __name__ == "__main__":
    model = load(sys.argv[1])
    if len(sys.argv) > 2:
        # MODEL OBS ACT OUT: raw f32 rows in, the predictions out (reed's tests use it).
        _, _, obs_path, act_path, out_path = sys.argv
        m = model.meta
        obs = torch.frombuffer(bytearray(open(obs_path, "rb").read()), dtype=torch.float32).reshape(-1, int(m["obs_dim"]))
        act = torch.frombuffer(bytearray(open(act_path, "rb").read()), dtype=torch.float32).reshape(-1, int(m["act_dim"]))
        with torch.no_grad():
            open(out_path, "wb").write(model(obs, act).numpy().astype("<f4").tobytes())
    else:
        print(model)
