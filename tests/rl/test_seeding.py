"""rl.seeding's golden values: every recorded dataset's episode seeds, noise streams and candidate
seeds come from mix() and digest(), so a change to either (a constant, the chaining, the shift, the
string encoding, the hash) silently changes every figure's draws. These literals were computed once
from the implementation and must never be edited to make a test pass: a failure here means the
seeding scheme changed, and every recorded dataset and README figure with it."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from rl.seeding import digest, mix

# mix(*values) for fixed inputs, as literal integers
MIX = [
    ((), 0),
    ((0,), 8147104208329303767),
    ((1,), 5225608189600411232),
    ((0, 0), 6017775124710473527),
    ((42,), 6839728766377637706),
    ((42, 7), 793502930448478848),
    ((7, 42), 3987307531202676702),
    ((-1,), 8245168133484221968),
    ((2**64 - 1,), 8245168133484221968),  # -1 wraps to 2^64 - 1
    ((2**64,), 8147104208329303767),  # wraps to 0
    ((0, 1, 2, 3), 735100177291612810),
    ((123456789, 2**63, -5), 5558071775480653522),
]

# digest(text) for fixed strings, as literal integers (the salts the library uses among them)
DIGEST = [
    ("", 724655455495936113),
    ("collect", 3860661286570705216),
    ("within-state rollouts", 1201095357346110934),
    ("branched candidates", 1533947944927280645),
    ("reach", 2997700543313388278),
    ("naïve ✓", 6413625187231137453),  # UTF-8, not the locale's encoding
]

# seeds as the library composes them: rl.data.collection's noise seed for seed=0, 1, 2
COMPOSED = [((0, "collect"), 363404674052430012), ((1, "collect"), 390087687126471497), ((2, "collect"), 3434115007819288724)]


@pytest.mark.parametrize(("values", "expected"), MIX)
def test_mix_golden_values(values, expected):
    assert mix(*values) == expected, f"rl.seeding.mix{values} changed: every recorded seed changes with it"


@pytest.mark.parametrize(("text", "expected"), DIGEST)
def test_digest_golden_values(text, expected):
    assert digest(text) == expected, f"rl.seeding.digest({text!r}) changed: every recorded seed changes with it"


@pytest.mark.parametrize(("args", "expected"), COMPOSED)
def test_composed_seed_golden_values(args, expected):
    seed, salt = args
    assert mix(seed, digest(salt)) == expected


def test_matches_the_published_references():
    """Independent of the code: SplitMix64's first output from state 0 is 0xE220A8397B1DCDAF
    (Vigna's splitmix64.c), and SHA-256 of the empty string starts e3 b0 c4 42 98 fc 1c 14."""
    assert mix(0) == 0xE220A8397B1DCDAF >> 1
    assert digest("") == int.from_bytes(bytes.fromhex("e3b0c44298fc1c14"), "little") >> 1


def test_values_fit_a_non_negative_int64_and_numpy_ints_agree():
    for values, expected in MIX:
        assert 0 <= expected < 2**63
    assert mix(np.int64(-1)) == mix(-1) and mix(np.uint64(5), np.int32(3)) == mix(5, 3)


@pytest.mark.parametrize("hashseed", ["0", "4242"])
def test_same_values_in_a_fresh_process_with_another_hash_seed(hashseed):
    """Nothing may depend on Python's per-process salted hash(): a fresh interpreter with another
    PYTHONHASHSEED gives the same integers."""
    code = (
        "import json, sys; from rl.seeding import mix, digest; "
        "cases = json.loads(sys.argv[1]); "
        "print(json.dumps({'mix': [mix(*v) for v in cases['mix']], 'digest': [digest(t) for t in cases['digest']]}))"
    )
    cases = {"mix": [list(v) for v, _ in MIX], "digest": [t for t, _ in DIGEST]}
    env = {**os.environ, "PYTHONHASHSEED": hashseed}
    out = subprocess.run(
        [sys.executable, "-c", code, json.dumps(cases)], env=env, capture_output=True, text=True, check=True, timeout=60
    )
    got = json.loads(out.stdout)
    assert got["mix"] == [e for _, e in MIX]
    assert got["digest"] == [e for _, e in DIGEST]
