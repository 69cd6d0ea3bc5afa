#!/usr/bin/env python3
"""An actor for a reed run in plain Python: it steps a Gymnasium env for reed's learner.

It needs eclipse-zenoh (1.10.2, the version reed links), numpy and gymnasium
(`deploy/setup.sh --gym` makes third_party/gym-venv with them). It speaks the actor's side of
reed's wire (docs/actor-protocol.md): it joins with the task file's sizes and identity,
steps its envs on the learner's credit with the newest policy the learner publishes (uniform
random actions before the first), sends the steps in batches, and answers evaluation
requests with deterministic episodes. Any env with a Box action space will do; actions in
[-1, 1] are scaled to the Box's [low, high].

    python3 examples/gym_actor.py --run NAME --connect tcp/127.0.0.1:PORT \\
        --spec examples/tasks/pendulum/pendulum.toml [--zenoh-config actor-a0.json5] \\
        [--id a0] [--envs 1] [--seed 0]
    python3 examples/gym_actor.py spec Pendulum-v1 --instruction "..." --reward=-16.3,0 > pendulum.toml

The spec is the run's task file (`task = "file:PATH"` on the learner), an [external] one:
its env, sizes, episode length and reward range. `spec` writes one for a Gymnasium id.
An env id may carry gymnasium.make's keyword arguments: "Hopper-v5(terminate_when_unhealthy=False)".
"""

import argparse
import ast
import collections
import hashlib
import json
import math
import os
import secrets
import struct
import sys
import tempfile
import time
import tomllib

import numpy as np

MAGIC, VERSION = b"RD", 3          # reed_net::PROTOCOL_VERSION
MAX_PAYLOAD = 64 << 20             # reed_net::wire::MAX_PAYLOAD
MAX_MESSAGE_SIZE = MAX_PAYLOAD + (1 << 20)
MAX_EVAL_EPISODES = 1000
PACE_LOST_S, JOIN_EVERY_S = 2.0, 1.0
EVAL_ANSWERS_KEPT = 8


def say(msg):
    print(f"gym actor: {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# The wire: b"RD", the protocol version (u16 LE), then bincode 2's standard encoding.

class Reader:
    """bincode 2 (standard configuration) from bytes."""

    def __init__(self, payload):
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"a payload of {len(payload)} bytes, over {MAX_PAYLOAD}")
        if payload[:2] != MAGIC or len(payload) < 4 or struct.unpack("<H", payload[2:4])[0] != VERSION:
            raise ValueError(f"not a reed message of protocol version {VERSION}")
        self.data, self.at = payload, 4

    def take(self, n):
        if self.at + n > len(self.data):
            raise ValueError("a truncated message")
        self.at += n
        return self.data[self.at - n:self.at]

    def u(self):
        b = self.take(1)[0]
        if b < 251:
            return b
        if b == 254:
            raise ValueError("a 128-bit integer")
        return int.from_bytes(self.take({251: 2, 252: 4, 253: 8}[b]), "little")

    def boolean(self):
        b = self.take(1)[0]
        if b > 1:
            raise ValueError(f"a bool of {b}")
        return b == 1

    def raw(self):
        return self.take(self.u())

    def string(self):
        return self.raw().decode("utf-8")

    def option(self, read):
        return read() if self.boolean() else None

    def end(self):
        if self.at != len(self.data):
            raise ValueError(f"{len(self.data) - self.at} bytes after the message")


def u(n):
    """An unsigned integer as bincode's varint."""
    if n < 251:
        return bytes([n])
    for marker, width in ((251, 2), (252, 4), (253, 8)):
        if n < 1 << (8 * width):
            return bytes([marker]) + n.to_bytes(width, "little")
    raise ValueError("too large")


def string(s):
    b = s.encode("utf-8")
    return u(len(b)) + b


def f32s(a):
    a = np.ascontiguousarray(a, dtype="<f4").ravel()
    return u(a.size) + a.tobytes()


def bools(v):
    return u(len(v)) + bytes(1 if x else 0 for x in v)


def message(*fields):
    return MAGIC + struct.pack("<H", VERSION) + b"".join(fields)


def encode_join(j):
    return message(string(j["actor"]), u(j["incarnation"]), string(j["task"]), u(j["obs_dim"]), u(j["act_dim"]),
                   u(j["qpos_dim"]), u(j["envs"]), u(j["window"]), u(j["sent"]), u(j["next_seq"]))


def encode_batch(b):
    return message(string(b["actor"]), u(b["incarnation"]), u(b["seq"]), u(b["env"]), u(b["policy_version"]),
                   u(b["obs_dim"]), u(b["act_dim"]), u(b["qpos_dim"]), f32s(b["obs"]), f32s(b["action"]),
                   u(0),  # sample: PPO's draws, none for SAC
                   f32s(b["next_obs"]), f32s(b["reward"]), bools(b["terminal"]), bools(b["episode_end"]),
                   f32s(b["qpos"]))


def encode_eval_result(r):
    returns = u(len(r["returns"])) + b"".join(struct.pack("<d", x) for x in r["returns"])
    return message(u(r["id"]), string(r["actor"]), u(r["step"]), u(r["policy_version"]), returns, u(0))


def decode_pace(payload):
    r = Reader(payload)
    p = {"actor": r.string(), "incarnation": r.u(), "granted": r.u(), "policy_version": r.u(),
         "finished": r.boolean(), "refused": r.option(r.string)}
    r.end()
    return p


def read_policy_update(r):
    return {"version": r.u(), "step": r.u(), "weights": r.raw()}


def decode_policy_update(payload):
    r = Reader(payload)
    p = read_policy_update(r)
    r.end()
    return p


def decode_eval_request(payload):
    r = Reader(payload)
    q = {"id": r.u(), "actor": r.string(), "step": r.u(), "episodes": r.u(), "policy": read_policy_update(r)}
    r.end()
    return q


def decode_run_info(payload):
    r = Reader(payload)
    info = {"task": r.string(), "obs_dim": r.u(), "act_dim": r.u(), "qpos_dim": r.u()}
    r.end()
    return info


# ---------------------------------------------------------------------------------------------
# The task file and the env

def parse_env(text):
    """'Hopper-v5(terminate_when_unhealthy=False)' -> ('Hopper-v5', {'terminate_when_unhealthy': False})."""
    text = text.strip()
    if "(" not in text:
        return text, {}
    try:
        if not text.endswith(")"):
            raise ValueError("no closing parenthesis")
        env_id, args = text[:-1].split("(", 1)
        call = ast.parse(f"f({args})", mode="eval").body
        if call.args or any(k.arg is None for k in call.keywords):
            raise ValueError("positional arguments")
        return env_id.strip(), {k.arg: ast.literal_eval(k.value) for k in call.keywords}
    except (SyntaxError, ValueError) as e:
        sys.exit(f"env {text!r}: give ID or ID(key=value, ...) with Python literals ({e})")


def load_spec(path):
    try:
        return read_spec(path)
    except (OSError, ValueError, KeyError, TypeError) as e:
        sys.exit(f"{path}: {e!r}")


def read_spec(path):
    """The [external] task file at `path`: its fields, and its identity as reed computes it
    (`reed_envs::TaskInfo::identity`: name@ and 16 hex digits of sha256(spec ++ model))."""
    with open(path, "rb") as f:
        data = f.read()
    spec = tomllib.loads(data.decode("utf-8"))
    ext = spec.get("external")
    if not isinstance(ext, dict):
        sys.exit(f"{path}: not an [external] task file (reed's own actor steps the others)")
    h = hashlib.sha256(data)
    model = None
    if "model" in spec:
        model = os.path.join(os.path.dirname(path), spec["model"])
        with open(model, "rb") as f:
            h.update(f.read())
    lo, hi = ext["reward"]
    return {"path": path, "name": spec["name"].strip(), "episode_len": int(spec["episode_len"]), "env": ext["env"],
            "obs_dim": int(ext["obs_dim"]), "act_dim": int(ext["act_dim"]), "reward": (float(lo), float(hi)),
            "obs_abs": float(spec.get("bounds", {}).get("obs_abs", 1e4)),
            "qpos_abs": float(spec.get("bounds", {}).get("qpos_abs", 1e4)), "model": model,
            "identity": f"{spec['name'].strip()}@{h.hexdigest()[:16]}"}


def make_env(env_text, episode_len=None):
    import gymnasium as gym
    env_id, kwargs = parse_env(env_text)
    if episode_len is not None:
        kwargs["max_episode_steps"] = episode_len  # the spec's episode length is the env's TimeLimit
    env = gym.make(env_id, **kwargs)
    if not isinstance(env.action_space, gym.spaces.Box) or not isinstance(env.observation_space, gym.spaces.Box):
        sys.exit(f"{env_id}: reed's policies act in Box action spaces on Box observations; this env has "
                 f"{env.action_space} and {env.observation_space}")
    low, high = env.action_space.low.ravel(), env.action_space.high.ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(low < high)):
        sys.exit(f"{env_id}: its action space {env.action_space} is not bounded on every axis")
    return env


def model_path(env):
    """The MJCF a MuJoCo env steps (None for others)."""
    return getattr(env.unwrapped, "fullpath", None) if hasattr(env.unwrapped, "data") else None


class Stepper:
    """One env: [-1, 1] actions scaled to its Box, flat float32 observations, qpos, failures."""

    def __init__(self, env, spec, qpos_dim):
        self.env, self.spec, self.qpos_dim = env, spec, qpos_dim
        self.low = env.action_space.low.ravel().astype(np.float64)
        self.high = env.action_space.high.ravel().astype(np.float64)

    def qpos(self):
        if self.qpos_dim == 0:
            return np.zeros(0, np.float32)
        return np.asarray(self.env.unwrapped.data.qpos, np.float32).ravel()

    def reset(self, seed=None):
        obs, _ = self.env.reset(seed=seed)
        self.t = 0
        return np.asarray(obs, np.float32).ravel()

    def step(self, action):
        """(next_obs, reward, terminated, episode_end), or None if the env failed (an observation
        or qpos not finite or beyond the spec's bounds, a reward not finite)."""
        a = self.low + (action.astype(np.float64) + 1.0) * 0.5 * (self.high - self.low)
        a = np.clip(a, self.low, self.high).reshape(self.env.action_space.shape)
        obs, reward, terminated, truncated, _ = self.env.step(a.astype(self.env.action_space.dtype))
        self.t += 1
        obs, qpos = np.asarray(obs, np.float32).ravel(), self.qpos()
        if not (math.isfinite(reward) and np.all(np.abs(obs) <= self.spec["obs_abs"])
                and np.all(np.abs(qpos) <= self.spec["qpos_abs"])):  # (NaN compares false)
            return None
        end = bool(terminated or truncated or self.t >= self.spec["episode_len"])
        return obs, float(reward), bool(terminated), end


# ---------------------------------------------------------------------------------------------
# The policy: examples/policy.py reads the learner's safetensors; SAC's draw is here.

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import policy as reed_policy  # noqa: E402  (examples/policy.py)


def load_policy(weights, obs_dim, act_dim):
    """A SAC actor from safetensors bytes, checked against the task's sizes: (policy, None) or
    (None, why)."""
    with tempfile.NamedTemporaryFile(suffix=".safetensors") as f:
        try:
            f.write(weights)
            f.flush()
            p = reed_policy.load(f.name)
            lo, hi = (float(x) for x in p.meta.get("log_std_bounds", "-5,2").split(","))
        except Exception as e:  # whatever the bytes are, a clear refusal, and the last good policy acts
            return None, "unreadable policy: " + str(e).replace(f.name + ": ", "")
    if p.architecture != reed_policy.SAC:
        return None, f"a {p.architecture} policy: this actor acts for SAC runs (PEBBLE, REED) only"
    if (p.obs_dim, p.act_dim) != (obs_dim, act_dim):
        return None, f"a policy for {p.obs_dim}->{p.act_dim} does not fit this task's {obs_dim}->{act_dim}"
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        return None, f"log_std_bounds {lo},{hi}"
    p.log_std_bounds = (np.float32(lo), np.float32(hi))
    return p, None


def sample_actions(p, obs, eps):
    """SAC's exploration action, tanh(mu + exp(log_std) * eps) with log_std squashed into its
    bounds (common/src/policy.rs's `act` with noise): [N, obs_dim] -> [N, act_dim]."""
    h = obs
    for i, (w, b) in enumerate(p.layers):
        h = h @ w.T + b
        if i + 1 < len(p.layers):
            h = np.maximum(h, np.float32(0))
    ad = p.act_dim
    lo, hi = p.log_std_bounds
    log_std = lo + np.float32(0.5) * (hi - lo) * (np.tanh(h[:, ad:]) + np.float32(1))
    return np.tanh(h[:, :ad] + np.exp(log_std) * eps).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# zenoh

def open_session(args):
    """A session as reed's own processes open one (net/src/session.rs): a peer by default,
    listening nowhere, connecting only where told."""
    import zenoh
    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    if args.mode or not args.zenoh_config:
        conf.insert_json5("mode", json.dumps(args.mode or "peer"))
    if not args.zenoh_config:
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/autoconnect", "{router: [], peer: [], client: []}")
        conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close", "600000000")
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_SIZE))
    try:
        user = conf.get_json("transport/auth/usrpwd/user")
    except Exception:
        user = None
    if isinstance(user, str) and user.startswith("actor-") and user != f"actor-{args.id}":
        sys.exit(f"--zenoh-config logs in as `{user}`, not as `actor-{args.id}`: start this actor with the config of "
                 f"its id (actor-{args.id}.json5 from `reed-learner credentials --actors ...`)")
    return zenoh, zenoh.open(conf)


def ask_spec(session, prefix, wait_s=600):
    """No --spec: the learner's task (`RunInfo`), if it is a task file this host can read."""
    say(f"no --spec: asking the learner of {prefix}/run")
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        for reply in session.get(f"{prefix}/run", timeout=1.0):
            if reply.ok is None:
                continue
            try:
                task = decode_run_info(bytes(reply.ok.payload.to_bytes()))["task"]
            except ValueError:
                continue
            path = task[len("file:"):] if task.startswith("file:") else None
            if path is None or not os.path.exists(path):
                sys.exit(f"the learner's task is {task!r}: pass --spec with this host's copy of its task file")
            return path
        time.sleep(1.0)
    sys.exit(f"no learner of this run said its task within {wait_s} s: pass --spec, or start the learner")


# ---------------------------------------------------------------------------------------------
# The actor

class Actor:
    def __init__(self, args, zenoh, session, spec):
        self.args, self.zenoh, self.session, self.spec = args, zenoh, session, spec
        self.prefix, self.id = f"reed/{args.run}", args.id
        self.envs = [make_env(spec["env"], spec["episode_len"]) for _ in range(args.envs)]
        env = self.envs[0]
        obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
        if (obs_dim, act_dim) != (spec["obs_dim"], spec["act_dim"]):
            sys.exit(f"{spec['env']} has {obs_dim} observations and {act_dim} actions, {spec['path']} says "
                     f"{spec['obs_dim']} and {spec['act_dim']}: write the spec again (`gym_actor.py spec`)")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        # qpos goes out only when the spec names the model the page draws them with.
        self.qpos_dim = 0
        if spec["model"] is not None:
            if model_path(env) is None:
                sys.exit(f"{spec['path']} names a model, but {spec['env']} is not a MuJoCo env: it has no qpos")
            self.qpos_dim = int(env.unwrapped.model.nq)
            with open(spec["model"], "rb") as a, open(model_path(env), "rb") as b:
                if a.read() != b.read():
                    say(f"warning: {spec['model']} is not the model {spec['env']} steps ({model_path(env)}): "
                        "the labelling page draws these qpos on the spec's model")
        self.steppers = [Stepper(e, spec, self.qpos_dim) for e in self.envs]
        self.eval_stepper = Stepper(make_env(spec["env"], spec["episode_len"]), spec, self.qpos_dim)
        self.eval_stepper.reset(seed=args.seed + 10_000)
        self.incarnation = secrets.randbits(64)
        self.rng = np.random.default_rng([args.seed, self.incarnation])
        self.join = {"actor": self.id, "incarnation": self.incarnation, "task": spec["identity"],
                     "obs_dim": obs_dim, "act_dim": act_dim, "qpos_dim": self.qpos_dim, "envs": args.envs,
                     "window": 2 * args.envs * args.batch, "sent": 0, "next_seq": 0}
        # Credit (cumulative grants against steps sent), batches, and the learner's presence.
        self.granted = self.sent = self.seq = 0
        self.joined, self.last_join, self.last_pace = False, None, time.monotonic()
        self.policy = self.previous = None  # (version, policy)
        self.refused_versions = set()
        self.answers = collections.deque(maxlen=EVAL_ANSWERS_KEPT)
        self.counts = collections.Counter()
        self.obs = [s.reset(seed=args.seed + i) for i, s in enumerate(self.steppers)]
        self.qpos = [s.qpos() for s in self.steppers]
        self.batches = [self.empty_batch(i) for i in range(args.envs)]

        z, key = zenoh, lambda what: f"{self.prefix}/{what}/{self.id}"
        self.token = session.liveliness().declare_token(key("alive/actor"))
        self.pace_sub = session.declare_subscriber(key("pace"), z.handlers.FifoChannel(1024))
        self.policy_sub = session.declare_subscriber(f"{self.prefix}/policy", z.handlers.RingChannel(1))
        self.eval_sub = session.declare_subscriber(key("eval/request"), z.handlers.FifoChannel(16))
        self.learners = session.liveliness().declare_subscriber(f"{self.prefix}/alive/learner/*", history=True)
        block = z.CongestionControl.BLOCK
        self.tx = session.declare_publisher(key("transitions"), congestion_control=block)
        self.join_pub = session.declare_publisher(key("join"), congestion_control=block)
        self.eval_pub = session.declare_publisher(key("eval/result"), congestion_control=block)

    def empty_batch(self, env):
        return {"actor": self.id, "incarnation": self.incarnation, "seq": 0, "env": env, "policy_version": 0,
                "obs_dim": self.obs_dim, "act_dim": self.act_dim, "qpos_dim": self.qpos_dim, "obs": [],
                "action": [], "next_obs": [], "reward": [], "terminal": [], "episode_end": [], "qpos": []}

    def version(self):
        return self.policy[0] if self.policy else 0

    def out_of_credit(self):
        return self.sent + len(self.envs) > self.granted

    # -- what comes in --

    def drain_paces(self):
        """Paces for this incarnation; out of credit, waits up to 20 ms for one. Returns
        'finished' at the run's end; exits on a refusal."""
        deadline = time.monotonic() + (0.02 if self.out_of_credit() else 0)
        while True:
            s = self.pace_sub.try_recv()
            if s is None:
                if time.monotonic() >= deadline:
                    return None
                time.sleep(0.001)
                continue
            deadline = 0  # (one came: take what else is queued, wait no more)
            try:
                p = decode_pace(bytes(s.payload.to_bytes()))
            except ValueError:
                self.counts["dropped"] += 1
                continue
            if p["actor"] != self.id or p["incarnation"] != self.incarnation:
                continue
            if p["refused"] is not None:
                self.close()
                sys.exit(f"the learner refused this actor: {p['refused']}")
            if p["finished"]:
                return "finished"
            if p["policy_version"] > 0 and p["granted"] > self.granted:
                self.close()
                sys.exit("the learner paces PPO rounds: this actor acts for SAC runs (PEBBLE, REED) only")
            self.granted = max(self.granted, p["granted"])
            self.joined, self.last_pace = True, time.monotonic()

    def watch_learners(self):
        """A learner leaving takes its credit with it: pause, and join whichever comes back."""
        while (s := self.learners.try_recv()) is not None:
            if s.kind == self.zenoh.SampleKind.DELETE:
                say("the learner left: pausing until one is back")
                self.granted = self.sent
            self.joined = False

    def rejoin(self):
        now = time.monotonic()
        stalled = self.out_of_credit() and now - self.last_pace > PACE_LOST_S
        if (not self.joined or stalled) and (self.last_join is None or now - self.last_join > JOIN_EVERY_S):
            self.last_join = now
            self.join_pub.put(encode_join({**self.join, "sent": self.sent, "next_seq": self.seq}))

    def take(self, update, how):
        """A policy update that is newer and not refused becomes the acting one."""
        if update["version"] <= self.version() or update["version"] in self.refused_versions:
            return
        p, why = load_policy(update["weights"], self.obs_dim, self.act_dim)
        if p is None:
            self.counts["policies refused"] += 1
            self.refused_versions.add(update["version"])
            say(f"policy v{update['version']} refused, the last good one acts: {why}")
            return
        if how:
            say(f"{how} the learner's policy v{update['version']}")
        self.previous, self.policy = self.policy or self.previous, (update["version"], p)

    def take_policy_update(self):
        s = self.policy_sub.try_recv()
        if s is not None:
            try:
                self.take(decode_policy_update(bytes(s.payload.to_bytes())), None)
            except ValueError:
                self.counts["dropped"] += 1

    def fetch_policy(self, timeout=2.0):
        for reply in self.session.get(f"{self.prefix}/policy", timeout=timeout):
            if reply.ok is not None:
                try:
                    self.take(decode_policy_update(bytes(reply.ok.payload.to_bytes())), "fetched")
                except ValueError:
                    self.counts["dropped"] += 1

    def serve_evals(self):
        while (s := self.eval_sub.try_recv()) is not None:
            try:
                req = decode_eval_request(bytes(s.payload.to_bytes()))
            except ValueError:
                self.counts["dropped"] += 1
                continue
            if req["actor"] != self.id:
                continue
            digest = hashlib.sha256(req["policy"]["weights"]).digest()
            asked = (req["id"], req["step"], req["policy"]["version"], digest)
            kept = next((a for k, a in self.answers if k == asked), None)
            if kept is not None:  # asked again (a request or its answer was lost): the same answer
                self.eval_pub.put(kept)
                continue
            if req["episodes"] > MAX_EVAL_EPISODES:
                say(f"an evaluation request of {req['episodes']} episodes (over {MAX_EVAL_EPISODES}): ignored")
                continue
            p, why = load_policy(req["policy"]["weights"], self.obs_dim, self.act_dim)
            if p is None:
                say(f"an evaluation of policy v{req['policy']['version']} refused: {why}")
                continue
            returns = self.evaluate(p, req["episodes"])
            answer = encode_eval_result({"id": req["id"], "actor": self.id, "step": req["step"],
                                         "policy_version": req["policy"]["version"], "returns": returns})
            self.eval_pub.put(answer)
            self.answers.append((asked, answer))
            self.counts["evaluations"] += 1
            say(f"evaluation at step {req['step']} (policy v{req['policy']['version']}): returns "
                + ", ".join(f"{r:.1f}" for r in returns))

    def evaluate(self, p, episodes):
        """The env's own returns of `episodes` deterministic episodes (one that fails is run
        again, up to `episodes` times)."""
        s, returns, failures = self.eval_stepper, [], 0
        while len(returns) < episodes:
            obs, total = s.reset(), 0.0
            while True:
                out = s.step(p.act(obs))
                if out is None:
                    if failures >= episodes:
                        sys.exit("evaluation episodes keep failing (values not finite or beyond the spec's bounds)")
                    failures += 1
                    break
                obs, reward, _, end = out
                total += reward
                if end:
                    returns.append(total)
                    break
        return returns

    # -- what goes out --

    def send(self, i):
        b = self.batches[i]
        self.batches[i] = self.empty_batch(i)
        b["seq"], self.seq = self.seq, self.seq + 1
        self.tx.put(encode_batch(b))
        self.counts["batches"] += 1

    def flush(self):
        for i, b in enumerate(self.batches):
            if b["reward"]:
                self.send(i)

    def choose_actions(self):
        """Every env's action in [-1, 1]: uniform before any policy, else SAC's draw. A policy
        whose actions are not finite is refused for good and the one before acts again."""
        n = len(self.envs)
        if self.policy is None:
            return self.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
        eps = self.rng.standard_normal((n, self.act_dim)).astype(np.float32)
        with np.errstate(all="ignore"):
            a = sample_actions(self.policy[1], np.stack(self.obs), eps)
        if np.all(np.isfinite(a)):
            return a
        v = self.policy[0]
        say(f"policy v{v} yields actions that are not finite: refused, the previous one acts")
        self.counts["policies refused"] += 1
        self.refused_versions.add(v)
        self.policy, self.previous = self.previous, None
        return None

    def step_all(self, actions):
        lo, hi = self.spec["reward"]
        stepped = 0
        for i, s in enumerate(self.steppers):
            out = s.step(actions[i])
            b = self.batches[i]
            if out is None:
                # The env failed: the last step buffered ends the episode (the learner lets a
                # short one go), and a new one starts.
                self.counts["episodes cut short after an env failure"] += 1
                if b["episode_end"]:
                    b["episode_end"][-1] = True
                self.obs[i], self.qpos[i] = s.reset(), s.qpos()
                continue
            next_obs, reward, terminated, end = out
            if not lo <= reward <= hi:
                if not self.counts["rewards clipped"]:
                    say(f"warning: a reward of {reward} outside {self.spec['path']}'s [{lo}, {hi}] (the learner would "
                        "refuse the batch): clipped into it; widen the spec's reward range")
                self.counts["rewards clipped"] += 1
                reward = min(max(reward, lo), hi)
            if terminated and not self.counts["terminated episodes"]:
                say(f"an episode terminated after {s.t} of {self.spec['episode_len']} steps: sent as terminal "
                    "(SAC does not bootstrap past it); reed's learner keeps only whole-length episodes for "
                    "segments and returns (docs/actor-protocol.md#episodes-that-terminate)")
            self.counts["terminated episodes"] += terminated
            b["obs"].append(self.obs[i])
            b["action"].append(actions[i])
            b["next_obs"].append(next_obs)
            b["reward"].append(reward)
            b["terminal"].append(terminated)
            b["episode_end"].append(end)
            b["qpos"].append(self.qpos[i])
            b["policy_version"] = self.version()
            self.obs[i] = s.reset() if end else next_obs
            self.qpos[i] = s.qpos()
            stepped += 1
            if len(b["reward"]) >= self.args.batch:
                self.send(i)
        self.sent += stepped
        self.counts["steps"] += stepped

    def run(self):
        self.fetch_policy()
        while True:
            if self.drain_paces() == "finished":
                say(f"the learner finished the run after {self.counts['steps']} steps")
                return
            self.watch_learners()
            self.rejoin()
            self.take_policy_update()
            self.serve_evals()
            if self.out_of_credit():
                self.flush()
                continue
            actions = self.choose_actions()
            if actions is not None:
                self.step_all(actions)

    def close(self):
        self.token.undeclare()
        self.session.close()

    def summary(self):
        c = self.counts
        return (f"actor {self.id}: {c['steps']} steps in {c['batches']} batches, {c['evaluations']} evaluations, "
                f"last policy v{self.version()}, {c['dropped']} bad messages dropped, "
                f"{c['episodes cut short after an env failure']} episodes cut short after an env failure, "
                f"{c['policies refused']} policies refused, {c['terminated episodes']} episodes terminated, "
                f"{c['rewards clipped']} rewards clipped")


def run(args):
    if args.envs < 1 or args.batch < 1 or args.envs > 4096:
        sys.exit("--envs (1 to 4096) and --batch must be positive")
    zenoh, session = open_session(args)
    spec = load_spec(args.spec or ask_spec(session, f"reed/{args.run}"))
    if args.env and parse_env(args.env) != parse_env(spec["env"]):
        sys.exit(f"--env {args.env}, but {spec['path']} is of {spec['env']}")
    actor = Actor(args, zenoh, session, spec)
    say(f"{args.id} joins reed/{args.run} with {spec['env']} as task {spec['identity']} ({actor.obs_dim} obs, "
        f"{actor.act_dim} actions, {actor.qpos_dim} qpos, {args.envs} envs)")
    if actor.qpos_dim == 0:
        say("no model in the spec: no qpos go out, so the labelling page cannot draw this task; "
            "label it with a scripted teacher (reed-teacher serve --kind oracle)")
    actor.run()
    print(actor.summary(), file=sys.stderr, flush=True)
    actor.close()


# ---------------------------------------------------------------------------------------------
# `spec`: an [external] task file for a Gymnasium env

def write_spec(args):
    import gymnasium
    env = make_env(args.env)
    env_id, _ = parse_env(args.env)
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    episode_len = args.episode_len or env.spec.max_episode_steps
    if not episode_len:
        sys.exit(f"{env_id} has no TimeLimit: give --episode-len")
    name = args.name or "".join(c if c.isalnum() or c in "-_" else "-" for c in env_id.lower())
    lines = [f"# {env_id} for reed: an [external] task, stepped by examples/gym_actor.py (gymnasium {gymnasium.__version__}).",
             f"name = {json.dumps(name)}",
             f"instruction = {json.dumps(args.instruction)}",
             f"episode_len = {episode_len:<10} # control steps per episode (the actor makes it the env's TimeLimit)"]
    model, xml = model_path(env), None
    if model is not None and args.out:
        xml = os.path.basename(model)
        lines.append(f"model = {json.dumps(xml):<16} # {env_id}'s own MJCF: the labelling page draws its qpos on it")
    elif model is not None:
        lines.append(f"# model = {json.dumps(os.path.basename(model))}   # copy {model} here to let people label it")
    if args.reward:
        lo, hi = (float(x) for x in args.reward.split(","))
        how = "as given to `gym_actor.py spec`"
    else:
        lo, hi, seen = estimate_reward(args.env, episode_len, args.episodes)
        how = (f"ESTIMATED from {args.episodes} random episodes (seen [{seen[0]:.4g}, {seen[1]:.4g}]), widened by "
               "its span each side: check it against the env's documentation")
        say(f"warning: the reward range is {how}")
    lines += ["", "[external]", f"env = {json.dumps(args.env)}", f"obs_dim = {obs_dim}", f"act_dim = {act_dim}",
              f"reward = [{lo!r}, {hi!r}]   # one step's reward, {how}; the learner refuses a batch outside it"]
    if model is not None and args.out:
        root = env.unwrapped.model.body(1).name
        lines += ["", "[camera]", "distance = 3.0", "azimuth = 90", "elevation = -10", f"follow = {json.dumps(root)}"]
    text = "\n".join(lines) + "\n"
    if not args.out:
        sys.stdout.write(text)
        return
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, f"{name}.toml"), "w") as f:
        f.write(text)
    if xml:
        with open(model, "rb") as src, open(os.path.join(args.out, xml), "wb") as dst:
            dst.write(src.read())
    say(f"wrote {os.path.join(args.out, name + '.toml')}" + (f" and {xml}" if xml else ""))


def estimate_reward(env_text, episode_len, episodes):
    env = make_env(env_text, episode_len)
    env.reset(seed=0)
    env.action_space.seed(0)
    seen = [math.inf, -math.inf]
    for _ in range(episodes):
        env.reset()
        while True:
            _, r, terminated, truncated, _ = env.step(env.action_space.sample())
            seen = [min(seen[0], r), max(seen[1], r)]
            if terminated or truncated:
                break
    span = max(seen[1] - seen[0], 1.0)
    return round(float(seen[0] - span), 3), round(float(seen[1] + span), 3), seen


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "spec":
        ap = argparse.ArgumentParser(prog="gym_actor.py spec", description="Write an [external] task file for a "
                                     "Gymnasium env: its sizes, TimeLimit and a reward range.")
        ap.add_argument("env", help='a Gymnasium id, with gymnasium.make\'s arguments if any: "Hopper-v5(a=1)"')
        ap.add_argument("--instruction", required=True, help="what people labelling it are asked to prefer")
        ap.add_argument("--name", help="the task's name (default: from the id)")
        ap.add_argument("--reward", help="LO,HI (as --reward=LO,HI): one step's reward range (default: estimated, with a warning)")
        ap.add_argument("--episodes", type=int, default=5, help="random episodes to estimate the reward range from")
        ap.add_argument("--episode-len", type=int, help="control steps per episode (default: the env's TimeLimit)")
        ap.add_argument("--out", help="write DIR/NAME.toml and, for a MuJoCo env, its model beside it "
                        "(default: the spec to standard output)")
        return write_spec(ap.parse_args(sys.argv[2:]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the run to join (keys under reed/<run>/)")
    ap.add_argument("--spec", help="the run's [external] task file (default: the learner's, if this host has it)")
    ap.add_argument("--env", help="the Gymnasium id (default: the spec's; given, it must be the spec's)")
    ap.add_argument("--id", default="a0", help="this actor's id, unique in the run")
    ap.add_argument("--envs", type=int, default=1, help="envs stepped in lockstep")
    ap.add_argument("--seed", type=int, default=0, help="env i is seeded seed + i; evaluations seed + 10000")
    ap.add_argument("--batch", type=int, default=50, help="steps per published batch, per env")
    ap.add_argument("--connect", action="append", default=[], help="endpoint(s), e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--mode", choices=["peer", "client"], help="zenoh mode (default: peer, or the config's)")
    ap.add_argument("--zenoh-config", help="a zenoh JSON5 config: the run's actor-ID.json5 where it has credentials")
    run(ap.parse_args())


if __name__ == "__main__":
    main()
