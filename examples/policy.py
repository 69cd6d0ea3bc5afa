#!/usr/bin/env python3
"""A reed run's policy in plain numpy: the deterministic action of its actor.safetensors.

Every run writes `runs/NAME/actor.safetensors`: the actor's weights under PyTorch's names and,
in the file's header (`__metadata__`), what network they make and how the action is formed.
This reads the file itself (an 8-byte little-endian header length, a JSON header, raw
little-endian float32s), so it needs only numpy, and computes the action reed's actors take
without noise: SAC's tanh(mean), PPO's clip(mean, -1, 1) after the observation normaliser.

    python3 examples/policy.py runs/NAME                       # prints the header
    python3 examples/policy.py runs/NAME --obs obs.jsonl       # an action per observation
    python3 examples/policy.py runs/NAME --obs obs.npy --out actions.npy
    python3 examples/policy.py policy.onnx --obs obs.jsonl     # the same, by onnxruntime

Observations: JSON lines, each an array of obs_dim numbers or an object with "obs" (as
`reed-actor rollout` prints them; `-` reads standard input), or a .npy of shape
[N, obs_dim]. Actions go to standard output as JSON lines, or to --out as a .npy. A model
from `reed-actor export --onnx` runs on onnxruntime (imported only then).

    import policy
    p = policy.load("runs/NAME")          # or the .safetensors file
    actions = p.act(obs)                   # [N, obs_dim] -> [N, act_dim]; [obs_dim] -> [act_dim]
"""

import argparse
import json
import os
import struct
import sys

import numpy as np

FORMAT = "reed actor"
# The newest header layout this reads (reed_common::policy::ACTOR_FORMAT_VERSION).
FORMAT_VERSION = 1
SAC, PPO = "sac_tanh_gaussian_mlp", "ppo_gaussian_mlp"
# Stable-baselines3's VecNormalize, for files written before the header named them.
OBS_NORM_EPS, OBS_NORM_CLIP = 1e-8, 10.0


def actor_file(path):
    """A run directory's actor.safetensors, or the file itself."""
    return os.path.join(path, "actor.safetensors") if os.path.isdir(path) else path


def read_safetensors(path):
    """(float32 arrays by name, metadata) of a safetensors file, every size checked."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        raise ValueError(f"{path}: {len(data)} bytes, too short for a safetensors file")
    (n,) = struct.unpack("<Q", data[:8])
    if n > len(data) - 8:
        raise ValueError(f"{path}: a {n}-byte header in a {len(data)}-byte file")
    header = json.loads(data[8:8 + n])
    if not isinstance(header, dict):
        raise ValueError(f"{path}: the header is not a JSON object")
    meta = header.pop("__metadata__", None) or {}
    body = data[8 + n:]
    tensors = {}
    for name, info in header.items():
        if info.get("dtype") != "F32":
            raise ValueError(f"{path}: '{name}' is {info.get('dtype')}, not F32")
        start, end = info["data_offsets"]
        shape = [int(d) for d in info["shape"]]
        if not 0 <= start <= end <= len(body) or end - start != 4 * int(np.prod(shape, dtype=np.int64)):
            raise ValueError(f"{path}: '{name}' {shape} does not fit bytes {start}..{end} of {len(body)}")
        tensors[name] = np.frombuffer(body, dtype="<f4", count=(end - start) // 4, offset=start).reshape(shape)
    return tensors, meta


def as_batch(obs, obs_dim, what):
    """Observations as float32 [N, obs_dim] (one observation is a batch of one), and whether
    it was one."""
    x = np.asarray(obs, dtype=np.float32)
    single = x.ndim == 1
    x = x.reshape(1, -1) if single else x
    if x.ndim != 2 or x.shape[1] != obs_dim:
        raise ValueError(f"observations of shape {np.shape(obs)}: this {what} takes [N, {obs_dim}]")
    return x, single


class Policy:
    """The deterministic action of a reed actor: `act(obs)`."""

    def __init__(self, tensors, meta, source="policy"):
        self.meta, self.source = meta, source
        version = meta.get("format_version")
        if version is not None:
            if meta.get("format") != FORMAT:
                raise ValueError(f"{source}: format {meta.get('format')!r}, not {FORMAT!r}")
            if int(version) > FORMAT_VERSION:
                raise ValueError(f"{source}: format_version {version}; this reads {FORMAT_VERSION} and older")
        # Files from before the header: the tensor names tell the architecture.
        self.architecture = meta.get("architecture") or (PPO if "pi.0.weight" in tensors else SAC)
        if self.architecture not in (SAC, PPO):
            raise ValueError(f"{source}: unknown architecture {self.architecture!r}")
        prefix = "pi" if self.architecture == PPO else "trunk"
        names = meta["layers"].split(",") if "layers" in meta else self._scan(tensors, prefix)
        self.layers = []
        for name in names:
            w, b = tensors.get(name + ".weight"), tensors.get(name + ".bias")
            if w is None or b is None:
                raise ValueError(f"{source}: no {name}.weight or {name}.bias")
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ValueError(f"{source}: {name} has weight {w.shape} and bias {b.shape}")
            if self.layers and self.layers[-1][0].shape[0] != w.shape[1]:
                raise ValueError(f"{source}: {name} takes {w.shape[1]} inputs, the layer before gives {self.layers[-1][0].shape[0]}")
            self.layers.append((w, b))
        if not self.layers:
            raise ValueError(f"{source}: no layers {prefix}.0, {prefix}.2, ...")
        for name, t in tensors.items():
            if not np.all(np.isfinite(t)):
                raise ValueError(f"{source}: '{name}' has a value that is not finite")
        self.tanh_hidden = meta.get("activation", "tanh" if self.architecture == PPO else "relu") == "tanh"
        self.obs_dim = self.layers[0][0].shape[1]
        out = self.layers[-1][0].shape[0]
        self.act_dim = out if self.architecture == PPO else out // 2
        self.norm = None
        if self.architecture == PPO and "obs_norm.mean" in tensors:
            mean, var = tensors["obs_norm.mean"], tensors["obs_norm.var"]
            if mean.shape != (self.obs_dim,) or var.shape != (self.obs_dim,):
                raise ValueError(f"{source}: obs_norm {mean.shape}, {var.shape} for {self.obs_dim} observations")
            eps = np.float32(meta.get("obs_norm_eps", OBS_NORM_EPS))
            clip = np.float32(meta.get("obs_norm_clip", OBS_NORM_CLIP))
            # In float32, as reed computes it: 1 / sqrt(var + eps).
            inv_std = (np.float32(1) / np.sqrt(var + eps)).astype(np.float32)
            self.norm = (mean, inv_std, clip)
        for key, want in (("obs_dim", self.obs_dim), ("act_dim", self.act_dim)):
            if key in meta and int(meta[key]) != want:
                raise ValueError(f"{source}: the header says {key} {meta[key]}, the weights {want}")

    @staticmethod
    def _scan(tensors, prefix):
        names, k = [], 0
        while f"{prefix}.{k}.weight" in tensors:
            names.append(f"{prefix}.{k}")
            k += 2
        return names

    def act(self, obs):
        """The deterministic action of each observation: [N, obs_dim] -> [N, act_dim] float32."""
        x, single = as_batch(obs, self.obs_dim, "policy")
        if not np.all(np.isfinite(x)):
            raise ValueError("observations must be finite")
        h = x
        if self.norm is not None:
            mean, inv_std, clip = self.norm
            h = np.clip((h - mean) * inv_std, -clip, clip)
        for i, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if i + 1 < len(self.layers):
                h = np.tanh(h) if self.tanh_hidden else np.maximum(h, np.float32(0))
        a = np.clip(h, -1, 1) if self.architecture == PPO else np.tanh(h[:, : self.act_dim])
        a = a.astype(np.float32)
        return a[0] if single else a


def load(path):
    """The policy of a run directory or an actor.safetensors file."""
    path = actor_file(path)
    tensors, meta = read_safetensors(path)
    return Policy(tensors, meta, source=path)


class OnnxPolicy:
    """A model from `reed-actor export --onnx`, on onnxruntime: the same `act(obs)`."""

    def __init__(self, path):
        import onnxruntime

        self.session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
        self.meta = dict(self.session.get_modelmeta().custom_metadata_map)
        self.obs_dim = self.session.get_inputs()[0].shape[1]

    def act(self, obs):
        x, single = as_batch(obs, self.obs_dim, "model")
        (a,) = self.session.run(["action"], {"obs": x})
        return a[0] if single else a


def read_observations(path):
    """[N, obs_dim] float32 from a .npy, or JSON lines (arrays, or objects with "obs")."""
    if path.endswith(".npy"):
        return np.load(path).astype(np.float32)
    f = sys.stdin if path == "-" else open(path)
    rows = []
    for i, line in enumerate(f):
        if not line.strip():
            continue
        v = json.loads(line)
        rows.append(v["obs"] if isinstance(v, dict) else v)
        if len(rows[-1]) != len(rows[0]):
            raise ValueError(f"{path} line {i + 1}: {len(rows[-1])} values, the first line has {len(rows[0])}")
    if not rows:
        raise ValueError(f"{path}: no observations")
    return np.array(rows, dtype=np.float32).reshape(len(rows), -1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a run directory, its actor.safetensors, or an exported .onnx model")
    ap.add_argument("--obs", help="observations: JSON lines (- for standard input) or a .npy")
    ap.add_argument("--out", help="write the actions here as a .npy instead of printing JSON lines")
    args = ap.parse_args(argv)
    p = OnnxPolicy(args.policy) if args.policy.endswith(".onnx") else load(args.policy)
    if args.obs is None:
        for k in sorted(p.meta):
            print(f"{k} = {p.meta[k]}")
        return
    actions = p.act(read_observations(args.obs))
    if args.out:
        np.save(args.out, actions)
    else:
        out = sys.stdout
        for row in actions:
            out.write(json.dumps([float(x) for x in row]) + "\n")


if __name__ == "__main__":
    try:
        main()
    except (ValueError, OSError, KeyError) as e:
        sys.exit(f"policy.py: {e}")
