"""Plans on fixed scenes are the same, bit for bit, as the fingerprints recorded in
``tests/data/plan_fingerprints.json``: a change meant to keep behaviour (a refactor,
a speed-up) must not move a single grasp, object, count or wire byte."""

from __future__ import annotations

import json

from plan_fingerprint import GOLDEN, fingerprints


def test_plans_match_the_recorded_fingerprints() -> None:
    expected = json.loads(GOLDEN.read_text())
    actual = fingerprints()
    assert sorted(actual) == sorted(expected), (
        "the set of cases changed: regenerate on purpose, see plan_fingerprint.py"
    )
    changed = {
        case: {
            key: (expected[case][key], actual[case][key])
            for key in expected[case]
            if expected[case][key] != actual[case][key]
        }
        for case in expected
        if expected[case] != actual[case]
    }
    assert not changed, f"plans changed (recorded, now): {json.dumps(changed, indent=1)}"
