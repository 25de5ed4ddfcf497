"""The demo's wire format, property-style with a seeded generator: every
client message ends in a valid command or a BadMessage (never another
exception, never a non-finite or out-of-range value), and frames round-trip.

CASES messages run in CI; VOLSPRING_LONG=1 runs 50x more."""
import json
import math
import os
import random

import numpy as np
import pytest

from volspring.apps.server.protocol import (LIMITS, MAX_PROBE_DISTANCE, MESSAGE_TYPES, BadMessage,
                                            pack_frame, parse_frame, parse_message)

CASES = 3000 * (50 if os.environ.get("VOLSPRING_LONG") else 1)
FIELDS = ("type", "position", "E", "nu", "mass", "scheme", "mode", "r", "on", "pad")


def _value(rng, depth=0):
    k = rng.randrange(12 if depth < 3 else 8)
    if k == 0:
        return rng.choice([0, 1, -1, 2**31, -2**63, 10**400 if rng.random() < 0.1 else 7])
    if k == 1:
        return rng.choice([0.0, -0.0, 1e-300, 1e300, 0.3, 0.495, 0.4950001, 3000.0, -5.5,
                           math.nan, math.inf, -math.inf])
    if k == 2:
        return rng.uniform(-20, 20)
    if k == 3:
        return rng.choice([True, False, None])
    if k == 4:
        return rng.choice(["A", "B", "a", "uniform", "runtime", "", "\u0000", "\ud800x", "é" * 5])
    if k == 5:
        return rng.choice(list(MESSAGE_TYPES) + ["teleport", "PROBE"])
    if k == 6:
        return [rng.uniform(-12, 12) for _ in range(rng.choice([3, 3, 3, 2, 4]))]
    if k == 7:
        return [rng.choice([0.0, "x", None, math.nan, True, 1e308]) for _ in range(3)]
    if k < 10:
        return [_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice(FIELDS): _value(rng, depth + 1) for _ in range(rng.randrange(4))}


def _message(rng):
    msg = {"type": rng.choice(list(MESSAGE_TYPES) + ["nope", 3, None])}
    for _ in range(rng.randrange(4)):
        msg[rng.choice(FIELDS[1:])] = _value(rng)
    text = json.dumps(msg) if rng.random() < 0.9 else json.dumps(_value(rng))
    r = rng.random()
    if r < 0.1:  # truncated
        text = text[:rng.randrange(len(text) + 1)]
    elif r < 0.2:  # one character replaced
        i = rng.randrange(len(text))
        text = text[:i] + rng.choice('{}[]",:\\ 0eE-\u0000') + text[i + 1:]
    return text


def _check(out):
    assert out["type"] in MESSAGE_TYPES
    for k, v in out.items():
        if k == "type":
            continue
        if isinstance(v, float):
            assert math.isfinite(v)
            lo, hi = LIMITS["radius"] if k == "r" else LIMITS[k]
            assert lo <= v <= hi, (k, v)
    if out["type"] == "probe":
        p = out["position"]
        assert len(p) == 3 and all(isinstance(c, float) and abs(c) <= MAX_PROBE_DISTANCE for c in p)
    if out["type"] == "scheme":
        assert out["scheme"] in ("A", "B")
    if out["type"] == "weights":
        assert out["mode"] in ("uniform", "runtime")
    if out["type"] == "gravity":
        assert out["on"] in (True, False)


def test_every_message_is_a_valid_command_or_a_clear_error():
    rng = random.Random(9)
    kinds = {"ok": 0, "bad": 0}
    for _ in range(CASES):
        text = _message(rng)
        try:
            out = parse_message(text)
        except BadMessage as exc:
            msg = str(exc)
            assert msg and "\n" not in msg and len(msg) < 400, msg
            kinds["bad"] += 1
            continue
        _check(out)
        kinds["ok"] += 1
    # the generator reaches both outcomes often enough to mean something
    assert kinds["ok"] > CASES // 20 and kinds["bad"] > CASES // 5, kinds


@pytest.mark.parametrize("n", [0, 1, 7, 2444])
def test_frames_round_trip(n):
    rng = np.random.default_rng(n)
    pos = rng.normal(size=(n, 3)).astype(np.float32)
    force = rng.normal(size=3)
    for cp, device in ((None, None), (rng.normal(size=3), None), (None, rng.normal(size=3))):
        stats = {"rate_hz": 999.5, "step_median_us": 600.0, "time": 1.5, "overruns": 3}
        f = parse_frame(pack_frame(2**32 + 5, pos, force, cp, stats, device))
        assert f["counter"] == 5 and f["n"] == n and f["contact"] == (cp is not None)
        assert (f["device"] is None) == (device is None)
        if device is not None:
            assert np.allclose(f["device"], device, rtol=2.0 ** -24, atol=0.0)  # float32 rounding
        assert np.array_equal(f["positions"], pos)
        assert np.allclose(f["force"], force, rtol=1e-6)
        assert f["stats"]["rate_hz"] == 999.5 and f["stats"]["step_p99_us"] == 0.0
        if cp is not None:
            assert np.allclose(f["contact_point"], cp, rtol=1e-6)
    with pytest.raises(ValueError):
        parse_frame(pack_frame(1, pos, force, None, {})[:-1] if n else b"VSPF")
