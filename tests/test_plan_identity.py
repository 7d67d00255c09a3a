"""Plans on fixed scenes are the same, bit for bit, as the fingerprints recorded in
``tests/data/plan_fingerprints.json``: a change meant to keep behaviour (a refactor,
a speed-up) must not move a single grasp, object, count or wire byte. Bit for bit on a
machine whose float kernels round as a recorded one's did (``float_signature``: the
recording machine, or one of ``other_machines``); elsewhere, everything that does not
hang on the last bit (see ``plan_fingerprint``)."""

from __future__ import annotations

import json

from plan_fingerprint import GOLDEN, fingerprints, float_signature, loose_differences, recorded_for


def test_plans_match_the_recorded_fingerprints() -> None:
    golden = json.loads(GOLDEN.read_text())
    actual = fingerprints()
    assert sorted(actual) == sorted(golden["cases"]), (
        "the set of cases changed: regenerate on purpose, see plan_fingerprint.py"
    )
    expected = recorded_for(golden, float_signature())
    if expected is None:
        # A machine whose rounding nobody recorded: the same plans up to the last bit
        # (counts, top scores), and deterministic here.
        again = fingerprints()
        assert again == actual, "planning the same scenes twice gave different plans on this machine"
        differences = loose_differences(golden["cases"], actual)
        assert not differences, f"plans changed (recorded, now): {json.dumps(differences, indent=1)}"
        return
    changed = {
        case: {key: (expected[case][key], now[key]) for key in now if expected[case][key] != now[key]}
        for case, now in actual.items()
    }
    changed = {case: diff for case, diff in changed.items() if diff}
    assert not changed, f"plans changed (recorded, now): {json.dumps(changed, indent=1)}"


def test_every_recorded_machine_has_every_case() -> None:
    # A machine added at one tree and left behind by a change of the cases would pass by
    # comparing nothing; the cases of every record are the same.
    golden = json.loads(GOLDEN.read_text())
    for signature, cases in golden.get("other_machines", {}).items():
        assert sorted(cases) == sorted(golden["cases"]), signature
        assert not loose_differences(golden["cases"], cases), signature
