"""Train the success MLP on executed grasp trials, evaluate it on a held-out family, export ONNX + card.

    OMP_NUM_THREADS=1 nice .venv/bin/python -m models.success_mlp.train \\
        --train data/grasp_trials/train.npz --test data/grasp_trials/held_out.npz \\
        --export models/success_mlp/v2

Data: the trials of ``models.pointnet_grasp.trials`` (the service's own candidates on
one rendered view, executed with the bench's protocol); ``--train`` may be given
more than once, e.g. a second run of one family with more views and another seed
(``TrialRows.load_all``: an object in two files is one object). It is fitted on the
trials the scorer will rank: those the analytic test keeps (force closure on the
observed normals), on every object, those wider than the opening included (they
are where a wide grasp does not hold, and the opening is a feature); the rejected
ones never reach it, so they are not what it should learn. The training families are split
4:1 by object (``models.grasp_success.fit.validation_objects``, a hash of the
name); the validation objects pick the epoch (early stopping on their log loss)
and the decline threshold. The held-out family (``--test``) is only evaluated.

Training: full-batch Adam (``--lr`` 0.001, ``--weight-decay`` 0.01), binary cross
entropy, up to ``--epochs`` 2000, the epoch with the lowest validation loss kept.
Seconds on one core.

What it reports, on the validation objects and on the held-out family, over the
grasps the "success" scorer offers (force closure on the observed normals, the
analytic veto it keeps) on objects that fit the opening:
- Brier score, expected calibration error and ROC AUC, against the analytic
  score through the shipped calibration (``grasp_success/v1``), on the same rows;
- top-1: per view, the executed trial each ranks first, and how often it held;
- the ablations: the same network on the five analytic metrics only (what the
  pose and opening features add), and on all but the two tapers (what they add);
- on the held-out family, the calibration by grasp opening (``held_out_by_opening``:
  per opening bin, the observed success against both mean predictions, over the
  offered trials and over each view's first-ranked): whether grasps at the limit of
  the opening hold as often as predicted;
- with ``--cross-family``, each training family held out in turn (``cross_family``):
  the network fitted on the other families alone (their own validation objects
  pick the epoch) and scored on every offered trial of the one left out. One
  held-out family is one draw of what "a family nobody trained on" means; this
  gives one per training family. With the objects' masses in the trials file, each
  left-out family's calibration by object mass too (``by_mass``), and the held-out
  family's (``held_out_by_mass``);
- with ``--cross-object``, the same with half of each training family's objects left
  out in turn (``cross_object``; the family's other half stays in the fit): unseen
  objects of a family the network has seen;
- with ``--leave-out-half FAMILY``, a model fitted without half of that family's objects
  (``--cross-object``'s half), whose names the report lists (``left_out_half``), for a
  simulation on objects of a seen family that the model has not seen;
- with ``--compare MODEL_DIR`` (repeatable), an exported model (a shipped one)
  scored on the same held-out rows, on the features its card names.
The reliability diagram on the held-out family goes into ``reliability.png``.

Decline default: on the validation objects, per view, the grasp the model ranks
first; the threshold that keeps the most successes minus failures
(``models.grasp_success.fit.threshold_table``), or ``--default-min-p-success`` where
the simulation measured a better one (the card says which).

Export (``models.onnx_export``): ``model.onnx`` (sigmoid inside, raw features in,
``p_success`` (B, 1) out), ``model.json`` (task ``grasp_success``, the feature
names, ``default_min_p_success``), ``MODEL_CARD.md``; onnxruntime against torch on
the held-out features at batch 1 and 256, latency at one plan's batch.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from models.grasp_success.fit import (
    calibration_metrics,
    name_digests,
    reliability_plot,
    threshold_table,
    validation_objects,
)
from models.onnx_export import check_parity, export_and_load, time_calls, write_card
from models.pointnet_grasp.dataset import git_commit
from models.pointnet_grasp.trials import fits_opening
from models.success_mlp.network import HIDDEN, Probability, SuccessMLP
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import METRIC_NAMES
from service.pipeline.success_features import FEATURE_NAMES, predict_success
from service.runtime.model_slots import REPO_MODELS_DIR
from service.runtime.onnx_model import OnnxModel
from service.runtime.success import CALIBRATION_FILE, load_calibration, p_success

LATENCY_BATCH = 256  # force-closure candidates of a plan of the standard scene, in round numbers
ANALYTIC_CALIBRATION = "grasp_success/v1"
# Views a trials file may hold per object (trials.py numbers them from 0): room for each
# file's own under one object's view ids when several files are fitted together.
VIEWS_PER_FILE = 100


@dataclass(frozen=True)
class TrialRows:
    """The columns of a trials file this training reads."""

    features: np.ndarray
    success: np.ndarray
    force_closure: np.ndarray  # what the analytic test keeps: the trials the scorer ranks
    offered: np.ndarray  # what the "success" scorer offers: force closure, object fits the opening
    analytic_score: np.ndarray
    view: np.ndarray  # one id per (object, view)
    object_index: np.ndarray
    object_names: np.ndarray
    families: np.ndarray  # per object
    masses: np.ndarray | None  # per object, kg (files made before they were recorded: None)

    @property
    def row_families(self) -> np.ndarray:
        """(M,) each trial's family."""
        return self.families[self.object_index]

    @classmethod
    def load(cls, path: Path) -> TrialRows:
        with np.load(path) as d:
            if "features" not in d.files:
                raise SystemExit(f"{path}: no 'features' (made before the success features; regenerate it)")
            if d["features"].shape[1] != len(FEATURE_NAMES):
                raise SystemExit(
                    f"{path}: {d['features'].shape[1]} feature columns, the service computes {len(FEATURE_NAMES)} "
                    f"({', '.join(FEATURE_NAMES)}): made before the last was added; regenerate it"
                )
            return cls(
                features=d["features"].astype(np.float32),
                success=d["success"].astype(bool),
                force_closure=d["analytic_class"] > 0,
                offered=(d["analytic_class"] > 0) & fits_opening(d),
                analytic_score=d["analytic_score"].astype(np.float64),
                view=d["object_index"] * 1000 + d["view_index"],
                object_index=d["object_index"],
                object_names=d["object_names"],
                families=d["object_family"],
                masses=d["object_mass"].astype(np.float64) if "object_mass" in d.files else None,
            )

    @classmethod
    def load_all(cls, paths: Sequence[Path]) -> TrialRows:
        """The trials of several files as one: an object named in two files is one object
        (the validation fifth and the halves go by name), and each file's views stay apart."""
        parts = [cls.load(path) for path in paths]
        if len(parts) == 1:
            return parts[0]
        names = list(dict.fromkeys(str(n) for part in parts for n in part.object_names))
        index_of = {name: i for i, name in enumerate(names)}
        families = [""] * len(names)
        masses = np.full(len(names), np.nan) if all(part.masses is not None for part in parts) else None
        object_index, view = [], []
        for file_number, part in enumerate(parts):
            remap = np.asarray([index_of[str(n)] for n in part.object_names], dtype=np.int64)
            for i, family in zip(remap, part.families):
                families[i] = str(family)
            if masses is not None and part.masses is not None:
                masses[remap] = part.masses
            object_index.append(remap[part.object_index])
            # a view id is object * 1000 + view; a file's own views are < VIEWS_PER_FILE
            view.append(remap[part.object_index] * 1000 + file_number * VIEWS_PER_FILE + part.view % 1000)
        return cls(
            features=np.concatenate([part.features for part in parts]),
            success=np.concatenate([part.success for part in parts]),
            force_closure=np.concatenate([part.force_closure for part in parts]),
            offered=np.concatenate([part.offered for part in parts]),
            analytic_score=np.concatenate([part.analytic_score for part in parts]),
            view=np.concatenate(view),
            object_index=np.concatenate(object_index),
            object_names=np.asarray(names),
            families=np.asarray(families),
            masses=masses,
        )


def fit_network(
    X: np.ndarray,
    y: np.ndarray,
    X_val: np.ndarray,
    y_val: np.ndarray,
    args: argparse.Namespace,
    names: tuple[str, ...],
) -> tuple[SuccessMLP, dict[str, Any]]:
    """Full-batch Adam on BCE; the state with the lowest validation loss. ``names``: the
    features the columns of ``X`` are; ``--decreasing``'s lower the logit outside the MLP."""
    torch.manual_seed(args.seed)
    if len(names) != X.shape[1]:
        raise ValueError(f"{X.shape[1]} feature columns, {len(names)} names: {names}")
    decreasing = tuple(names.index(n) for n in args.decreasing if n in names)
    net = SuccessMLP(n_features=X.shape[1], decreasing=decreasing)
    net.mean.copy_(torch.from_numpy(X.mean(axis=0)))
    net.std.copy_(torch.from_numpy(np.maximum(X.std(axis=0), 1e-3)))
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    loss_fn = nn.BCEWithLogitsLoss()
    Xt, yt = torch.from_numpy(X), torch.from_numpy(y.astype(np.float32))
    Xv, yv = torch.from_numpy(X_val), torch.from_numpy(y_val.astype(np.float32))
    best = (float("inf"), 0, {k: v.clone() for k, v in net.state_dict().items()})
    for epoch in range(args.epochs):
        net.train()
        optimizer.zero_grad()
        loss = loss_fn(net(Xt), yt)
        loss.backward()
        optimizer.step()
        net.eval()
        with torch.no_grad():
            val = float(loss_fn(net(Xv), yv))
        if val < best[0]:
            best = (val, epoch + 1, {k: v.clone() for k, v in net.state_dict().items()})
    net.load_state_dict(best[2])
    net.eval()
    return net, {"best_epoch": best[1], "validation_loss": best[0], "epochs": args.epochs}


def predict(net: SuccessMLP, X: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        return torch.sigmoid(net(torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32)))).numpy()


def first_per_view(scores: np.ndarray, view: np.ndarray) -> np.ndarray:
    """Indices of the trial ``scores`` ranks first (first of ties) in each view."""
    rows_of: dict[int, list[int]] = collections.defaultdict(list)
    for i, v in enumerate(view):
        rows_of[int(v)].append(i)
    return np.asarray([rows[int(np.argmax(scores[rows]))] for rows in map(np.asarray, rows_of.values())], int)


def top1(scores: np.ndarray, success: np.ndarray, view: np.ndarray) -> dict[str, float]:
    """Per view, the trial ``scores`` ranks first: how often it held."""
    firsts = first_per_view(scores, view)
    return {"views": len(firsts), "success": float(success[firsts].mean()) if len(firsts) else float("nan")}


# The ablations: the same network on a subset of the features, on the held-out family
# (metrics key -> the card's row label, the features it reads).
ABLATIONS: dict[str, tuple[str, tuple[str, ...]]] = {
    "held_out_family_metrics_only": ("the five metrics only", METRIC_NAMES),
    "held_out_family_without_tapers": (
        "without the two tapers",
        tuple(n for n in FEATURE_NAMES if not n.startswith("taper")),
    ),
    # Heights above the table in metres are a family's sizes as much as the grasp's pose:
    # without them, only the depth below the object's top (below_top) says where the grasp is.
    "held_out_family_without_heights": (
        "without the two heights (grasp centre, object top)",
        tuple(n for n in FEATURE_NAMES if n not in ("height", "object_top")),
    ),
    # the object's and its rigid body's alike: a model reads one or the other
    "held_out_family_without_volume": (
        "without the volume",
        tuple(n for n in FEATURE_NAMES if n not in ("object_volume", "body_volume")),
    ),
    "held_out_family_without_gravity": (
        "without the weight's lever and torque",
        tuple(n for n in FEATURE_NAMES if not n.startswith("gravity") and n not in ("body_lever", "body_torque")),
    ),
    "held_out_family_without_pad_fills": (
        "without the two pad fills",
        tuple(n for n in FEATURE_NAMES if not n.startswith("pad_")),
    ),
}


def scored(p: np.ndarray, success: np.ndarray, view: np.ndarray) -> dict[str, Any]:
    """Calibration and top-1 of probabilities ``p`` on rows with these outcomes and views."""
    return calibration_metrics(p, success) | {"top1": top1(p, success, view)}


def scored_by_models(models: dict[str, OnnxModel], rows: TrialRows) -> dict[str, dict[str, Any]]:
    """``scored`` of each exported model's p_success (``--compare``) on ``rows``' offered trials."""
    offered = rows.offered
    return {
        name: scored(
            predict_success(model, rows.features).astype(np.float64)[offered],
            rows.success[offered],
            rows.view[offered],
        )
        for name, model in models.items()
    }


def evaluate(p: np.ndarray, analytic_p: np.ndarray, rows: TrialRows, mask: np.ndarray) -> dict[str, Any]:
    """The model's p and the calibrated analytic score on the same offered rows."""
    y, view = rows.success[mask], rows.view[mask]
    return {
        "success_mlp": scored(p[mask], y, view),
        "analytic": calibration_metrics(analytic_p[mask], y) | {"top1": top1(rows.analytic_score[mask], y, view)},
    }


# Grasp openings (cm) the held-out calibration is split by: the last bins are the grasps
# at the gripper's limit (Baxter opens 5.77 cm; the sampler adds 6 mm to an object's
# extent), where executed grasps slip most.
OPENING_BINS_CM = (0.0, 3.0, 4.0, 4.5, 5.0, 5.5, 10.0)


def binned_calibration(
    values: np.ndarray,
    edges: tuple[float, ...],
    key: str,
    p: np.ndarray,
    analytic_p: np.ndarray,
    success: np.ndarray,
) -> list[dict[str, Any]]:
    """Per bin of ``values`` between consecutive ``edges`` (named ``key`` in each row):
    trials, the observed success rate and the mean predicted p of the model and of the
    calibrated analytic score: where either is over- or under-confident."""
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (values >= lo) & (values < hi)
        n = int(inside.sum())
        rows.append(
            {
                key: [lo, hi],
                "trials": n,
                "success": float(success[inside].mean()) if n else None,
                "success_mlp_p": float(p[inside].mean()) if n else None,
                "analytic_p": float(analytic_p[inside].mean()) if n else None,
            }
        )
    return rows


def by_opening(
    p: np.ndarray, analytic_p: np.ndarray, success: np.ndarray, width_ratio: np.ndarray, max_width: float
) -> list[dict[str, Any]]:
    """``binned_calibration`` by grasp opening (``OPENING_BINS_CM``); ``width_ratio``: the
    opening / ``max_width`` (the feature)."""
    return binned_calibration(width_ratio * max_width * 100.0, OPENING_BINS_CM, "opening_cm", p, analytic_p, success)


# Object masses (kg) the calibration is split by. The cell weighs an object by its volume
# (``client.sim.assets.object_mass``, 0.02-0.5 kg) and the grip is the same for all, so a
# heavy object slips where a light one holds; only ``object_volume`` stands in for the mass
# (and ``gravity_torque``, its product with the lever).
MASS_BINS_KG = (0.0, 0.05, 0.15, 0.3, 1.0)


def columns_of(names: tuple[str, ...], among: tuple[str, ...] = FEATURE_NAMES) -> list[int]:
    """Where ``names`` sit in ``among`` (a trials file's columns are ``FEATURE_NAMES``)."""
    return [among.index(n) for n in names if n in among]


def feature_list(text: str) -> tuple[str, ...]:
    """``a,b,c`` on the command line -> ("a", "b", "c")."""
    return tuple(n for n in text.split(",") if n)


def fitted_names(args: argparse.Namespace) -> tuple[str, ...]:
    """The features the network is fitted on: all but ``--without-features``."""
    return tuple(n for n in FEATURE_NAMES if n not in args.without_features)


def ablation_names(listed: tuple[str, ...], fitted: tuple[str, ...]) -> tuple[str, ...]:
    """An ablation's features (``ABLATIONS``) among those the fit reads, in its order."""
    return tuple(n for n in listed if n in fitted)


def left_out_scores(
    data: TrialRows, is_val: np.ndarray, analytic_p: np.ndarray, args: argparse.Namespace, left_out: np.ndarray
) -> dict[str, Any] | None:
    """The network and each ablation fitted on the trials outside ``left_out`` (their
    validation objects pick the epoch), evaluated on the offered trials inside it, beside the
    calibrated analytic score there; None where there is nothing to fit or to score."""
    kept = ~left_out & data.force_closure
    fit_rows, val_rows = kept & ~is_val, kept & is_val
    test = left_out & data.offered
    if not fit_rows.any() or not val_rows.any() or not test.any():
        return None
    y, view = data.success[test], data.view[test]
    fitted = fitted_names(args)
    X_fitted = data.features[:, columns_of(fitted)]

    def fitted_scores(names: tuple[str, ...]) -> tuple[np.ndarray, dict[str, Any]]:
        X = X_fitted[:, columns_of(names, among=fitted)]
        net, info = fit_network(X[fit_rows], data.success[fit_rows], X[val_rows], data.success[val_rows], args, names)
        p = predict(net, X[test])
        return p, scored(p, y, view) | {"best_epoch": info["best_epoch"]}

    full_p, full = fitted_scores(fitted)
    ablations: dict[str, Any] = {}
    for key, (_, listed) in ABLATIONS.items():
        ablations[key] = fitted_scores(ablation_names(listed, fitted))[1]
    by_mass = None
    if data.masses is not None:
        mass = data.masses[data.object_index[test]]
        by_mass = binned_calibration(mass, MASS_BINS_KG, "mass_kg", full_p, analytic_p[test], y)
    return {
        "objects": int(len(np.unique(data.object_index[test]))),
        "by_mass": by_mass,
        "success_mlp": full,
        "analytic": calibration_metrics(analytic_p[test], y) | {"top1": top1(data.analytic_score[test], y, view)},
        "ablations": ablations,
    }


def train_files(args: argparse.Namespace) -> str:
    return ", ".join(str(path) for path in args.train)


def half_of_objects(names: np.ndarray) -> np.ndarray:
    """Indices of half the objects, by a hash of the name (salted: not the validation fifth's)."""
    return np.flatnonzero(name_digests(names, salt="half/") % 2 == 1)


def left_out_by_family(
    data: TrialRows, is_val: np.ndarray, analytic_p: np.ndarray, args: argparse.Namespace, *, halves: bool
) -> dict[str, dict[str, Any]]:
    """``left_out_scores`` with each training family left out in turn (``--cross-family``), or
    with half of each family's objects (``halves``, ``--cross-object``: the family's other
    half stays in the fit, so these are unseen objects of a family it has seen)."""
    family = data.row_families
    within = np.isin(data.object_index, half_of_objects(data.object_names)) if halves else np.ones(len(family), bool)
    results = {
        f: left_out_scores(data, is_val, analytic_p, args, (family == f) & within) for f in sorted(set(family.tolist()))
    }
    return {f: r for f, r in results.items() if r is not None}


def train(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(1)
    start = time.perf_counter()
    data = TrialRows.load_all(args.train)
    test = TrialRows.load(args.test) if args.test is not None else None
    validation = validation_objects(data.object_names)
    is_val = np.isin(data.object_index, validation)
    calibration = load_calibration(REPO_MODELS_DIR / ANALYTIC_CALIBRATION / CALIBRATION_FILE)
    compared = {str(path): OnnxModel(path) for path in args.compare}  # loaded once for every trials file

    def analytic_p(rows: TrialRows) -> np.ndarray:
        return p_success(calibration, rows.analytic_score, "analytic").astype(np.float64)

    names = fitted_names(args)
    X, y = data.features[:, columns_of(names)], data.success
    X_test = test.features[:, columns_of(names)] if test is not None else None
    # --leave-out-half F: half of family F's objects (``half_of_objects``) kept out of the fit and the
    # validation, so that the simulation can try the model on them (their names go in the report)
    left_out = np.zeros(len(data.success), dtype=bool)
    if args.leave_out_half is not None:
        left_out = (data.row_families == args.leave_out_half) & np.isin(
            data.object_index, half_of_objects(data.object_names)
        )
        if not left_out.any():
            raise SystemExit(f"--leave-out-half {args.leave_out_half}: no trial of that family in {train_files(args)}")
    fit_rows = ~is_val & data.force_closure & ~left_out
    val_rows = is_val & data.force_closure & ~left_out
    net, fit_info = fit_network(X[fit_rows], y[fit_rows], X[val_rows], y[val_rows], args, names)
    metrics: dict[str, Any] = {
        "fit": fit_info,
        "trials": {"fit": int(fit_rows.sum()), "validation": int(val_rows.sum())},
    }
    p_val = predict(net, X)
    metrics["validation"] = evaluate(p_val, analytic_p(data), data, is_val & data.offered)

    # The decline default: per validation view, the offered grasp the model ranks first.
    offered_val = np.flatnonzero(is_val & data.offered)
    firsts = offered_val[first_per_view(p_val[offered_val], data.view[offered_val])]
    table = threshold_table(p_val[firsts], y[firsts])
    best = max(table, key=lambda row: (row["net"], -row["threshold"]))
    metrics["default_min_p_success"] = best["threshold"] if best["net"] > 0 else 0.0
    metrics["default_min_p_success_from"] = "validation objects: the threshold table's most successes minus failures"
    if args.default_min_p_success is not None:
        metrics["default_min_p_success"] = args.default_min_p_success
        metrics["default_min_p_success_from"] = "--default-min-p-success (measured in simulation: the README's sweep)"
    metrics["threshold_table_validation"] = table

    if test is not None and X_test is not None:
        p_test, analytic_p_test = predict(net, X_test), analytic_p(test)
        metrics["held_out_family"] = evaluate(p_test, analytic_p_test, test, test.offered)
        for key, (_, listed) in ABLATIONS.items():  # each fit seeds itself: the order does not matter
            ablated_names = ablation_names(listed, names)
            columns = columns_of(ablated_names, among=names)
            ablated, _ = fit_network(
                X[fit_rows][:, columns], y[fit_rows], X[val_rows][:, columns], y[val_rows], args, ablated_names
            )
            p_ablated = predict(ablated, X_test[:, columns])[test.offered]
            metrics[key] = scored(p_ablated, test.success[test.offered], test.view[test.offered])
        offered = np.flatnonzero(test.offered)
        firsts_test = offered[first_per_view(p_test[offered], test.view[offered])]
        metrics["threshold_table_held_out_family"] = threshold_table(p_test[firsts_test], test.success[firsts_test])
        width_ratio = test.features[:, FEATURE_NAMES.index("width_ratio")].astype(np.float64)
        max_width = BAXTER_ELECTRIC.max_width  # the trials' gripper
        metrics["held_out_by_opening"] = {
            "offered": by_opening(
                p_test[offered], analytic_p_test[offered], test.success[offered], width_ratio[offered], max_width
            ),
            "ranked_first": by_opening(
                p_test[firsts_test],
                analytic_p_test[firsts_test],
                test.success[firsts_test],
                width_ratio[firsts_test],
                max_width,
            ),
        }
        if test.masses is not None:
            metrics["held_out_by_mass"] = binned_calibration(
                test.masses[test.object_index[offered]],
                MASS_BINS_KG,
                "mass_kg",
                p_test[offered],
                analytic_p_test[offered],
                test.success[offered],
            )
        metrics["held_out_family_trials"] = int(test.offered.sum())
        metrics["held_out_family_compare"] = scored_by_models(compared, test)
        metrics["test_families"] = sorted(set(test.families.tolist()))
    # Other held-out trials (the held-out family resting on a base box, say): the same rows as the
    # held-out family's first table, without the ablations.
    metrics["also_tested"] = {}
    for path in args.also_test:
        other = TrialRows.load(path)
        p_other = predict(net, other.features[:, columns_of(names)])
        metrics["also_tested"][str(path)] = {
            **evaluate(p_other, analytic_p(other), other, other.offered),
            "compare": scored_by_models(compared, other),
            "families": sorted(set(other.families.tolist())),
        }
    metrics["train_families"] = sorted(set(data.families.tolist()))
    if args.leave_out_half is not None:
        metrics["left_out_half"] = {
            "family": args.leave_out_half,
            "objects": sorted({str(data.object_names[i]) for i in data.object_index[left_out]}),
        }
    if args.cross_family:
        metrics["cross_family"] = left_out_by_family(data, is_val, analytic_p(data), args, halves=False)
    if args.cross_object:
        metrics["cross_object"] = left_out_by_family(data, is_val, analytic_p(data), args, halves=True)
    metrics["objects"] = {
        "fit": int(len(data.object_names) - len(validation)),
        "validation": int(len(validation)),
        "held_out_family": int(len(test.object_names)) if test is not None else 0,
    }
    metrics["train_s"] = round(time.perf_counter() - start, 1)
    if args.export is not None:
        out = Path(args.export)
        out.mkdir(parents=True, exist_ok=True)
        if test is not None:
            reliability_plot(
                out / "reliability.png",
                {
                    "success_mlp": (p_test[test.offered], test.success[test.offered]),
                    f"analytic ({ANALYTIC_CALIBRATION})": (analytic_p_test[test.offered], test.success[test.offered]),
                },
                f"held-out family ({', '.join(metrics['test_families'])})",
            )
        metrics["export"] = export(net, X_test if X_test is not None else X, out, metrics, args)
    return metrics


def export(net: SuccessMLP, X_check: np.ndarray, out: Path, metrics: dict[str, Any], args: argparse.Namespace):
    graph = Probability(net).eval()
    names = fitted_names(args)
    example = torch.from_numpy(np.ascontiguousarray(X_check[:4], dtype=np.float32))
    card: dict[str, Any] = {
        "name": "success_mlp",
        "version": out.name,
        "task": "grasp_success",
        "inputs": {"features": [-1, len(names)]},
        "outputs": {"p_success": [-1, 1]},
        "feature_names": list(names),
        # the columns that only lower p_success (outside the MLP), and their slopes per std
        "decreasing_features": {
            names[int(i)]: slope for i, slope in zip(net.decreasing.tolist(), net.slopes().tolist(), strict=True)
        },
        "preprocessing": {
            "features": "service.pipeline.success_features.grasp_features (raw, table frame; "
            "standardisation is inside the graph)",
        },
        "default_min_p_success": metrics["default_min_p_success"],
    }
    model = export_and_load(graph, (example,), out, card, output_names=("p_success",))
    parity = check_parity(graph, model, {"features": X_check}, batch_sizes=(1, LATENCY_BATCH))
    batch = np.ascontiguousarray(np.resize(X_check, (LATENCY_BATCH, X_check.shape[1])), dtype=np.float32)
    timing = time_calls(partial(model.run, {"features": batch}), runs=200, warmup=20)
    latency = {"batch": LATENCY_BATCH, "median_ms": timing.median_ms, "p90_ms": timing.p90_ms, "threads": 1}
    card |= {
        "metrics": {
            key: metrics[key]
            for key in ("validation", "held_out_family", *ABLATIONS, "held_out_family_trials")
            if key in metrics
        }
        | {"onnx_parity_max_abs": parity, "latency": latency},
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "trained": args.command,
        "git_commit": git_commit(),
    }
    write_card(out, card)
    onnx_bytes = (out / "model.onnx").stat().st_size
    (out / "MODEL_CARD.md").write_text(model_card(card, metrics, args, onnx_bytes))
    return {"parity_max_abs": parity, "latency": latency, "onnx_bytes": onnx_bytes}


def _pct(value: float | None) -> str:
    return "-" if value is None or value != value else f"{value:.1%}"


def _row(name: str, m: dict[str, Any]) -> str:
    return (
        f"| {name} | {m['trials']} | {_pct(m['success_rate'])} | {_pct(m['mean_p_success'])} | {m['brier']:.3f} | "
        f"{m['ece']:.3f} | {m['auc']:.3f} | {_pct(m['top1']['success'])} ({m['top1']['views']} views) |"
    )


def _left_out_tables(results: dict[str, dict[str, Any]], title: str, first_column: str) -> list[str]:
    """The card's tables of a left-out evaluation (``left_out_scores`` by name): AUC and
    top-1 of the network, its ablations and the analytic score; then by object mass."""
    if not results:
        return []
    lines = [
        "",
        f"{title} (the analytic score's calibration saw every training family; its AUC and top-1 are its "
        "ranking's). AUC, then top-1 success:",
        "",
        f"| {first_column} | objects | trials | success | success_mlp | "
        + " | ".join(label for label, _ in ABLATIONS.values())
        + " | analytic |",
        "|---|---:|---:|---:|---|" + "---|" * len(ABLATIONS) + "---|",
    ]
    for name, m in results.items():
        mlp = m["success_mlp"]
        cells = [mlp, *(m["ablations"][key] for key in ABLATIONS), m["analytic"]]
        lines.append(
            f"| {name} | {m['objects']} | {mlp['trials']} | {_pct(mlp['success_rate'])} | "
            + " | ".join(f"{c['auc']:.3f}, {_pct(c['top1']['success'])}" for c in cells)
            + " |"
        )
    with_mass = {name: m["by_mass"] for name, m in results.items() if m.get("by_mass")}
    if with_mass:
        bins = [f"{lo:g}-{hi:g} kg" for lo, hi in zip(MASS_BINS_KG[:-1], MASS_BINS_KG[1:], strict=True)]
        lines += [
            "",
            "The same by the object's mass in the cell: observed success / the network's mean p_success "
            "(offered trials):",
            "",
            f"| {first_column} | " + " | ".join(bins) + " |",
            "|---|" + "---|" * len(bins),
        ]
        for name, rows in with_mass.items():
            lines.append(
                f"| {name} | "
                + " | ".join(
                    f"{_pct(r['success'])} / {_pct(r['success_mlp_p'])} ({r['trials']})" if r["trials"] else "-"
                    for r in rows
                )
                + " |"
            )
    return lines


def model_card(card: dict[str, Any], metrics: dict[str, Any], args: argparse.Namespace, onnx_bytes: int) -> str:
    objects = metrics["objects"]
    lines = [
        f"# success_mlp/{card['version']}: the executed-success model",
        "",
        "The probability that executing a grasp holds, from the grasp's analytic metrics and its pose "
        "against the table and the opening (`service.pipeline.success_features`), learned from executed "
        "grasps in the simulated Baxter cell (`models/pointnet_grasp/trials.py`). The scorer `success` "
        "ranks the force-closure candidates by it; every grasp carries it as `p_success`, and an object "
        f"whose best grasp is below `default_min_p_success` = {card['default_min_p_success']} is declined "
        f"(chosen by: {metrics['default_min_p_success_from']}).",
        "",
        f"- data: {metrics['trials']['fit']} executed force-closure trials on {objects['fit']} objects of the families "
        f"{', '.join(metrics['train_families'])} (`{train_files(args)}`), {metrics['trials']['validation']} more on "
        f"{objects['validation']} validation objects; evaluated on the held-out families "
        f"{', '.join(metrics.get('test_families', [])) or '-'} ({objects['held_out_family']} objects, `{args.test}`)",
        f"- command: `{card['trained']}`",
        f"- network: features {len(card['feature_names'])} ({', '.join(card['feature_names'])}) -> {HIDDEN} -> "
        f"{HIDDEN} -> 1"
        + "".join(
            f"; minus {name} x {slope:.3f} per std on the logit (outside the MLP)"
            for name, slope in card["decreasing_features"].items()
        )
        + f", {card['parameters']} parameters; best epoch {metrics['fit']['best_epoch']} of {metrics['fit']['epochs']}",
        f"- size: {onnx_bytes / 1024:.1f} KiB (`model.onnx`); latency: median "
        f"{card['metrics']['latency']['median_ms']:.3f} ms for {LATENCY_BATCH} grasps (one thread, onnxruntime)",
        f"- parity: max |torch - onnxruntime| = {card['metrics']['onnx_parity_max_abs']:.2e}",
        f"- git commit: {card['git_commit']}",
        "",
        "Over the grasps the scorer offers (force closure on the observed normals) on objects that fit the "
        "opening. Top-1: per view, the executed trial ranked first and how often it held (the trials per view "
        "are the analytic top grasp and a random draw, so this compares the two rankings on those only).",
        "",
        "| ranking | trials | success | mean p_success | Brier | ECE | AUC | top-1 success |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for split in ("validation", "held_out_family"):
        if split not in metrics:
            continue
        lines.append(_row(f"success_mlp, {split.replace('_', ' ')}", metrics[split]["success_mlp"]))
        lines.append(_row(f"analytic ({ANALYTIC_CALIBRATION}), {split.replace('_', ' ')}", metrics[split]["analytic"]))
    lines += [
        _row(f"ablation: {label}, held-out family", metrics[key])
        for key, (label, _) in ABLATIONS.items()
        if key in metrics
    ]
    lines += [
        _row(f"`{Path(path).parent.name}/{Path(path).name}` (exported before), held-out family", m)
        for path, m in metrics.get("held_out_family_compare", {}).items()
    ]
    for path, other in metrics.get("also_tested", {}).items():  # --also-test
        where = f"`{path}` ({', '.join(other['families'])})"
        lines.append(_row(f"success_mlp, {where}", other["success_mlp"]))
        lines.append(_row(f"analytic ({ANALYTIC_CALIBRATION}), {where}", other["analytic"]))
        lines += [
            _row(f"`{Path(model).parent.name}/{Path(model).name}` (exported before), {where}", m)
            for model, m in other["compare"].items()
        ]
    lines += _left_out_tables(
        metrics.get("cross_family", {}),
        "Each training family left out in turn (`--cross-family`): fitted on the others, scored on every "
        "offered trial of the one left out",
        "family left out",
    )
    lines += _left_out_tables(
        metrics.get("cross_object", {}),
        "Half of each training family's objects left out in turn (`--cross-object`; the other half stays in "
        "the fit): unseen objects of a family it has seen",
        "half left out",
    )
    lines += [
        "",
        "Declining the first-ranked grasp of a view below a threshold, validation objects:",
        "",
        "| threshold | declined | successes lost | failures avoided |",
        "|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r['threshold']:.2f} | {_pct(r['declined'])} | {r['successes_lost']} | {r['failures_avoided']} |"
        for r in metrics["threshold_table_validation"]
    ]
    lines += [
        "",
        "The reliability diagram on the held-out family is `reliability.png`.",
        "",
        "Limits: single objects in one camera view of the cell; clutter is not in the trials. The features "
        "describe the grasp, not the object's shape beyond its height, so what the analytic metrics miss "
        "about the surface the model misses too.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m models.success_mlp.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--train",
        type=Path,
        action="append",
        required=True,
        help="trials of the training families (.npz; repeatable: the files' trials together)",
    )
    parser.add_argument("--test", type=Path, default=None, help="trials of the held-out family (.npz)")
    parser.add_argument(
        "--also-test",
        type=Path,
        action="append",
        default=[],
        metavar="NPZ",
        help="more held-out trials to score the fit, the analytic score and --compare models on (repeatable)",
    )
    parser.add_argument("--export", type=Path, default=None, help="model directory to write (models/success_mlp/v2)")
    parser.add_argument("--epochs", type=int, default=2000)
    # Chosen on the validation objects: on data/grasp_trials_v3, --lr 0.01 --weight-decay 0.001
    # stopped at epoch 28 with a validation ROC AUC of 0.809; these defaults at epoch 294, 0.828
    # (the reports' fit.best_epoch and validation.success_mlp.auc).
    parser.add_argument("--lr", type=float, default=0.001)
    parser.add_argument("--weight-decay", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--default-min-p-success",
        type=float,
        default=None,
        help="the card's decline threshold; unset: the validation objects' threshold table picks it",
    )
    parser.add_argument("--report", type=Path, default=None, help="also write the metrics as JSON here")
    parser.add_argument(
        "--cross-family", action="store_true", help="also fit without each training family and score on it"
    )
    parser.add_argument(
        "--without-features",
        type=feature_list,
        default=(),
        metavar="NAMES",
        help="comma-separated features to fit without (the card lists what the model reads)",
    )
    parser.add_argument(
        "--decreasing",
        type=feature_list,
        default=(),
        metavar="NAMES",
        help="comma-separated features that may only lower p_success, outside the MLP (the network's docstring)",
    )
    parser.add_argument(
        "--leave-out-half",
        metavar="FAMILY",
        default=None,
        help="keep half of FAMILY's objects (--cross-object's halves) out of the fit; the report names them",
    )
    parser.add_argument(
        "--cross-object",
        action="store_true",
        help="also fit without half of each training family's objects and score on that half",
    )
    parser.add_argument(
        "--compare",
        type=Path,
        action="append",
        default=[],
        metavar="MODEL_DIR",
        help="an exported success model to score on the same held-out trials (repeatable)",
    )
    args = parser.parse_args(argv)
    unknown = [n for n in args.without_features if n not in FEATURE_NAMES]
    if unknown:
        parser.error(f"--without-features: unknown {unknown}; the features are {', '.join(FEATURE_NAMES)}")
    unfitted = [n for n in args.decreasing if n not in fitted_names(args)]
    if unfitted:
        parser.error(f"--decreasing: {unfitted} not among the fitted features")
    args.command = "python -m models.success_mlp.train " + " ".join(argv if argv is not None else sys.argv[1:])
    metrics = train(args)
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(metrics, indent=2) + "\n")
    keys = (
        "fit",
        "validation",
        "held_out_family",
        *ABLATIONS,
        "held_out_family_compare",
        "also_tested",
        "held_out_by_opening",
        "held_out_by_mass",
        "cross_family",
        "cross_object",
    )
    shown = {k: metrics[k] for k in keys if k in metrics}
    print(json.dumps(shown | {"default_min_p_success": metrics["default_min_p_success"]}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
