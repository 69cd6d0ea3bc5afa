#!/usr/bin/env python3
"""A teacher for a reed run in plain Python: it answers the learner's queries over zenoh.

It needs only the `eclipse-zenoh` package (1.10.2, the version reed links). The messages are
reed's wire format (docs/teacher-protocol.md): b"RD", the protocol version (u16 LE), then
the message in bincode 2's standard encoding — integers as varints (< 251 one byte; 251,
252, 253 mark a u16, u32, u64 that follows, little-endian), floats as IEEE little-endian,
strings and sequences as a varint length and their items, an enum as its variant's index.

This one labels as an oracle would: the segment with the larger sum of true rewards is
preferred (B-Pref's `sum_r_t_1 < sum_r_t_2` rule, without its skip and equal thresholds).
Put your own judgement in `label()`: a model, a person at a console, a VR rig.

    python3 examples/python_teacher.py --run NAME --connect tcp/127.0.0.1:PORT \
        [--zenoh-config runs/NAME/zenoh/teacher.json5] [--id py]
"""

import argparse
import json
import struct
import sys
import time

import zenoh

MAGIC, VERSION = b"RD", 3
PREFER_FIRST, PREFER_SECOND, EQUAL, SKIP = 0, 1, 2, 3  # reed_common::Label, in order


class Reader:
    """bincode 2 (standard configuration) from bytes."""

    def __init__(self, data):
        self.data, self.at = data, 0

    def take(self, n):
        if self.at + n > len(self.data):
            raise ValueError("a truncated message")
        out = self.data[self.at:self.at + n]
        self.at += n
        return out

    def varint(self):
        b = self.take(1)[0]
        if b < 251:
            return b
        width = {251: 2, 252: 4, 253: 8, 254: 16}[b]
        return int.from_bytes(self.take(width), "little")

    def f32s(self):
        n = self.varint()
        return list(struct.unpack(f"<{n}f", self.take(4 * n)))

    def f64(self):
        return struct.unpack("<d", self.take(8))[0]

    def string(self):
        return self.take(self.varint()).decode("utf-8")


def varint(n):
    if n < 251:
        return bytes([n])
    for marker, width in ((251, 2), (252, 4), (253, 8)):
        if n < 1 << (8 * width):
            return bytes([marker]) + n.to_bytes(width, "little")
    raise ValueError("too large")


def decode_query(payload):
    """A TeacherQuery as a dict (common/src/wire.rs, field by field)."""
    if payload[:2] != MAGIC or struct.unpack("<H", payload[2:4])[0] != VERSION:
        raise ValueError("not a reed message of protocol version %d" % VERSION)
    r = Reader(payload[4:])
    q = {"id": r.varint(), "task": r.string(), "round": r.varint(), "margin": r.f64(), "qpos_dim": r.varint(),
         "asked_before": r.varint(), "budget": r.varint(), "pairs": []}
    for _ in range(r.varint()):
        pair = []
        for _ in range(2):
            pair.append({"rewards": r.f32s(), "qpos": r.f32s()})
        q["pairs"].append(pair)
    if r.at != len(r.data):
        raise ValueError("bytes after the query")
    return q


def encode_answer(query_id, teacher, labels):
    """A TeacherAnswer {id, teacher, labels}."""
    t = teacher.encode("utf-8")
    body = varint(query_id) + varint(len(t)) + t + varint(len(labels)) + b"".join(varint(l) for l in labels)
    return MAGIC + struct.pack("<H", VERSION) + body


def label(first, second):
    """Which segment of a pair is better: here, the larger sum of true rewards."""
    return PREFER_SECOND if sum(first["rewards"]) < sum(second["rewards"]) else PREFER_FIRST


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--zenoh-config", help="a zenoh JSON5 config (a run's teacher.json5)")
    ap.add_argument("--id", default="py")
    ap.add_argument("--delay-s", type=float, default=0.0, help="wait this long before each answer")
    ap.add_argument("--learner-wait-s", type=float, default=10.0,
                    help="say so when no learner is reached in this long")
    args = ap.parse_args()

    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    if not args.zenoh_config:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    session = zenoh.open(conf)
    prefix = f"reed/{args.run}"
    # The liveliness token tells the learner a teacher is here: it resends its open query.
    token = session.liveliness().declare_token(f"{prefix}/alive/teacher/{args.id}")
    seen = set()
    print(f"python teacher {args.id} ready on {prefix}/teacher/query", flush=True)
    queries = session.declare_subscriber(f"{prefix}/teacher/query")
    # A peer that the learner refused (no credentials, a wrong password) is not told: zenoh's
    # peer mode opens the session anyway and retries in the background. Say so, once.
    learners = session.liveliness().declare_subscriber(f"{prefix}/alive/learner/*", history=True)
    waited = time.monotonic()
    while learners.try_recv() is None:
        if time.monotonic() - waited > args.learner_wait_s:
            print(f"no learner reached in {args.learner_wait_s:g} s on {prefix}: check --connect, and --zenoh-config "
                  "(the run's teacher.json5: a teacher without the run's login is refused in silence); "
                  "still waiting", file=sys.stderr, flush=True)
            break
        time.sleep(0.1)
    for sample in queries:
        try:
            q = decode_query(bytes(sample.payload.to_bytes()))
        except ValueError as e:
            print(f"dropping a message: {e}", flush=True)
            continue
        labels = [label(a, b) for a, b in q["pairs"]]
        if q["id"] not in seen:  # (a resent query is answered again at once)
            seen.add(q["id"])
            time.sleep(args.delay_s)
        session.put(f"{prefix}/teacher/labels", encode_answer(q["id"], f"python:{args.id}", labels))
        print(f"answered query {q['id']}: {len(labels)} labels (round {q['round']}, "
              f"{q['asked_before'] + len(labels)} of {q['budget']})", flush=True)
    del token


if __name__ == "__main__":
    main()
