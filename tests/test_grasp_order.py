"""The security-score order (service.pipeline.grasp_order) on hand-built relation graphs."""

from __future__ import annotations

import pytest

from service.core.params import OrderParams
from service.core.results import Relation
from service.pipeline.grasp_order import plan_order, size_class
from service.pipeline.relations import RelationEdge, relations_by_object


def rel(edges: list[tuple[int, str, int]], p: float = 0.9) -> dict[int, tuple[Relation, ...]]:
    """(a, kind, b) with kind in UD/DU/LS/SL -> relations per object, through the same
    conversion the pipeline uses."""
    return relations_by_object([RelationEdge(a, b, kind, p) for a, kind, b in edges], 0.5)


def test_tower_of_three_is_picked_top_down():
    # 0 on the table, 1 on 0, 2 on 1. The middle one is "top" like the top one;
    # give it the better class so only the constraint keeps it second.
    relations = rel([(0, "UD", 1), (1, "UD", 2)])
    order = plan_order([0, 1, 2], relations, {0: "cube", 1: "pyramid", 2: "cube"}, {0: 0.04, 1: 0.04, 2: 0.04})
    assert order.top == {1, 2} and order.bottom == {0} and not order.discrete
    assert order.scores[1].total > order.scores[2].total  # delta alone would pick the middle first
    assert order.order == (2, 1, 0)
    assert order.broken == ()


def test_leaning_object_before_its_support():
    # 3 leans against 4 (LS from 3's view); 4 is otherwise a plain bottom object.
    relations = rel([(3, "LS", 4)])
    assert {r.kind for r in relations[3]} == {"leans_on"} and {r.kind for r in relations[4]} == {"leaned_on_by"}
    order = plan_order([4, 3], relations, {3: "cube", 4: "pyramid"}, {3: 0.12, 4: 0.04})
    assert order.sets == {3: "top", 4: "bottom"}
    assert order.order == (3, 4)
    # SL is the same relation named from the other end
    assert plan_order([4, 3], rel([(4, "SL", 3)]), {}, {}).order == (3, 4)


def test_discrete_objects_first_and_paper_scores():
    relations = rel([(0, "UD", 1)])
    order = plan_order([0, 1, 2], relations, {0: "cube", 1: "cube", 2: "cube"}, {0: 0.12, 1: 0.04, 2: 0.08})
    assert order.discrete == {2}
    assert order.order[0] == 2
    s = order.scores
    assert (s[2].relation, s[2].shape, s[2].size) == (3.0, 0.1, 0.02)  # discrete, cube, medium
    assert (s[1].relation, s[1].size) == (2.0, 0.03)  # top, small
    assert (s[0].relation, s[0].size) == (1.0, 0.01)  # bottom, large
    assert s[2].total == pytest.approx(3.12)
    assert order.order == (2, 1, 0)


def test_class_then_size_break_delta():
    # All discrete: pyramid > cylinder > cube (0.3 / 0.2 / 0.1), then small before large.
    classes = {0: "cube", 1: "cylinder", 2: "pyramid", 3: "cube"}
    extents = {0: 0.12, 1: 0.04, 2: 0.04, 3: 0.04}
    order = plan_order([0, 1, 2, 3], {}, classes, extents)
    assert order.order == (2, 1, 3, 0)


def test_ties_go_to_the_smaller_id():
    order = plan_order([7, 3, 5], {}, {}, {})
    assert len({s.total for s in order.scores.values()}) == 1
    assert order.order == (3, 5, 7)


def test_cycle_is_broken_at_the_least_probable_constraint():
    relations = relations_by_object(
        [RelationEdge(0, 1, "UD", 0.9), RelationEdge(1, 2, "UD", 0.6), RelationEdge(2, 0, "UD", 0.8)], 0.5
    )
    order = plan_order([0, 1, 2], relations, {}, {})
    # 1 supports 2 is the weakest claim: dropped, so 1 may go before 2; then 0 waits for 1, 2 for 0.
    assert order.broken == ((1, 2),)
    assert order.order == (1, 0, 2)


def test_low_probability_relations_do_not_count():
    relations = relations_by_object([RelationEdge(0, 1, "UD", 0.4)], OrderParams().relation_min_probability)
    order = plan_order([0, 1], relations, {}, {})
    assert order.discrete == {0, 1}


def test_size_bins_and_overrides():
    params = OrderParams()
    assert [size_class(x, params) for x in (0.03, 0.05, 0.07, 0.10, 0.2)] == [
        "small",
        "small",
        "medium",
        "medium",
        "large",
    ]
    custom = OrderParams(
        relation_discrete=0.0, relation_top=5.0, class_scores={**OrderParams().class_scores, "cube": 1.0}
    )
    order = plan_order([0, 1, 2], rel([(0, "UD", 1)]), {0: "cube", 1: "cube", 2: "cube"}, {}, custom)
    assert order.order[0] == 1 and order.scores[1].shape == 1.0  # top now outranks discrete
