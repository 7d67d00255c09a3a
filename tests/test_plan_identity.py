"""Plans on fixed scenes are the same, bit for bit, as the fingerprints recorded in
``tests/data/plan_fingerprints.json``: a change meant to keep behaviour (a refactor,
a speed-up) must not move a single grasp, object, count or wire byte. Bit for bit on a
machine whose float kernels round as the recording one's did (``float_signature``);
elsewhere, everything that does not hang on the last bit (see ``plan_fingerprint``)."""

from __future__ import annotations

import json

from plan_fingerprint import GOLDEN, TOP_SCORE_TOLERANCE, fingerprints, float_signature

EXACT_KEYS = ("grasps", "objects")  # the same on every machine the tree has run on


def test_plans_match_the_recorded_fingerprints() -> None:
    golden = json.loads(GOLDEN.read_text())
    expected = golden["cases"]
    actual = fingerprints()
    assert sorted(actual) == sorted(expected), (
        "the set of cases changed: regenerate on purpose, see plan_fingerprint.py"
    )
    if golden["float_signature"] == float_signature():
        keys = tuple(expected[next(iter(expected))])
    else:
        # Another machine's rounding: the same plans up to the last bit, and deterministic here.
        keys = EXACT_KEYS
        again = fingerprints()
        assert again == actual, "planning the same scenes twice gave different plans on this machine"
        for case in expected:
            recorded, now = expected[case]["top_score"], actual[case]["top_score"]
            assert (recorded is None) == (now is None), case
            if recorded is not None:
                assert abs(recorded - now) <= TOP_SCORE_TOLERANCE, (case, recorded, now)
    changed = {
        case: {key: (expected[case][key], now[key]) for key in keys if expected[case][key] != now[key]}
        for case, now in actual.items()
    }
    changed = {case: diff for case, diff in changed.items() if diff}
    assert not changed, f"plans changed (recorded, now): {json.dumps(changed, indent=1)}"
