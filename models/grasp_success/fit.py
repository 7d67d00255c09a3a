"""The success calibration: what a grasp's ranking score says about the chance it holds.

    python -m models.grasp_success.fit --train data/grasp_trials/train.npz \\
        --test data/grasp_trials/held_out.npz --out models/grasp_success/v1

From executed trials (``models.pointnet_grasp.trials``), per scorer (analytic,
learned, combined), an isotonic (monotone non-decreasing) map from the scorer's
score to the executed success rate, fitted on the trials that scorer would offer
(analytic and combined: the ones the analytic test keeps; learned: every one with
a crop), on the objects that fit the opening (narrowest width of the mesh <= the
Baxter gripper's 5.77 cm: the service declines the others by their width). It is
fitted on the training families only, 4:1 by object into fit and validation;
the held-out family (``--test``) is only evaluated.

The service reads ``calibration.json`` (``service.runtime.success``): every grasp
gets ``p_success`` from it, and an object whose best grasp is below
``default_min_p_success`` is declined. That default is measured here: on the
training families' top grasps (the one a planner executes), the threshold that
keeps the most successes minus failures, i.e. attempt when a success is at least
as likely as a failure once the calibration is right, read off the validation
objects.

Writes ``calibration.json``, ``MODEL_CARD.md`` and ``reliability.png`` (the
reliability diagram on the held-out family) to ``--out``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.optimize import isotonic_regression
from scipy.stats import mannwhitneyu

from models.pointnet_grasp.dataset import git_commit
from models.pointnet_grasp.trials import fits_opening

SCORERS = ("analytic", "learned", "combined")
THRESHOLDS = tuple(round(t, 2) for t in np.arange(0.05, 0.96, 0.05))
VALIDATION_FRACTION = 0.2
MIN_BLOCK = 20  # trials per isotonic knot at least: fewer is noise, not calibration


@dataclass(frozen=True)
class Trials:
    """The columns of a trials file this fit reads."""

    success: np.ndarray
    scores: dict[str, np.ndarray]
    kept: dict[str, np.ndarray]  # scorer -> the trials it would offer
    top: np.ndarray
    object_index: np.ndarray
    object_names: np.ndarray
    families: np.ndarray  # per object

    @classmethod
    def load(cls, path: Path) -> Trials:
        """The trials on objects that fit the opening: the service declines the others by
        their width (``service.pipeline.decline``) and offers no grasp to calibrate."""
        with np.load(path) as d:
            fits = fits_opening(d)
            fc = (d["analytic_class"] > 0) & fits
            learned = d["learned_score"]
            return cls(
                success=d["success"].astype(bool),
                scores={"analytic": d["analytic_score"], "learned": learned, "combined": d["combined_score"]},
                kept={"analytic": fc, "learned": np.isfinite(learned) & fits, "combined": fc & np.isfinite(learned)},
                top=d["analytic_top"].astype(bool) & fits,
                object_index=d["object_index"],
                object_names=d["object_names"],
                families=d["object_family"],
            )

    def rows_of_objects(self, objects: np.ndarray) -> np.ndarray:
        return np.isin(self.object_index, objects)


def name_digests(names: np.ndarray, salt: str = "") -> np.ndarray:
    """(K,) int per object name: its salted SHA-256, first 32 bits. Splits by these do not
    depend on the objects' order, and two salts give two independent splits."""
    return np.array([int(hashlib.sha256(f"{salt}{n}".encode()).hexdigest()[:8], 16) for n in names])


def validation_objects(names: np.ndarray) -> np.ndarray:
    """Indices of the validation objects: a fixed fifth by a hash of the name (not by position)."""
    return np.flatnonzero(name_digests(names) % 1000 < VALIDATION_FRACTION * 1000)


def fit_isotonic(scores: np.ndarray, success: np.ndarray) -> tuple[list[float], list[float]]:
    """Knots (score, p) of the isotonic fit, blocks merged to at least MIN_BLOCK trials."""
    order = np.argsort(scores, kind="stable")
    x, y = scores[order].astype(float), success[order].astype(float)
    # Pool into bins of MIN_BLOCK trials first (the last takes the remainder), then
    # isotonic on the bin means, weighted by their sizes.
    starts = np.arange(max(1, len(x) // MIN_BLOCK)) * MIN_BLOCK
    bins = [slice(a, b) for a, b in zip(starts, [*starts[1:], len(x)])]
    bx = np.array([x[s].mean() for s in bins])
    by = np.array([y[s].mean() for s in bins])
    bw = np.array([s.stop - s.start for s in bins], float)
    fitted = isotonic_regression(by, weights=bw, increasing=True).x
    knots_x, knots_p = [], []
    for value in np.unique(fitted):  # one knot per constant block, at its weighted mean score
        block = fitted == value
        knots_x.append(float(np.average(bx[block], weights=bw[block])))
        knots_p.append(float(np.clip(value, 0.0, 1.0)))
    if len(knots_x) == 1:  # a flat fit still needs two knots
        knots_x, knots_p = [float(x.min()), float(x.max()) + 1e-6], knots_p * 2
    return knots_x, knots_p


def apply(knots: tuple[list[float], list[float]], scores: np.ndarray) -> np.ndarray:
    return np.interp(scores, knots[0], knots[1])


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """ROC AUC: the Mann-Whitney U of the successes' scores over the failures', normalised."""
    positives, negatives = scores[labels], scores[~labels]
    if len(positives) == 0 or len(negatives) == 0:
        return float("nan")
    return float(mannwhitneyu(positives, negatives).statistic / (len(positives) * len(negatives)))


def calibration_metrics(p: np.ndarray, success: np.ndarray, bins: int = 10) -> dict[str, float]:
    if len(p) == 0:
        return {"trials": 0}
    y = success.astype(float)
    index = np.minimum((p * bins).astype(int), bins - 1)
    ece = sum(abs(p[index == b].mean() - y[index == b].mean()) * (index == b).mean() for b in np.unique(index))
    return {
        "trials": len(p),
        "success_rate": float(y.mean()),
        "mean_p_success": float(p.mean()),
        "brier": float(((p - y) ** 2).mean()),
        "ece": float(ece),
        "auc": auc(p, success.astype(bool)),
    }


def threshold_table(p_top: np.ndarray, success_top: np.ndarray) -> list[dict[str, float]]:
    """Declining the top grasps below each threshold: successes lost, failures avoided."""
    rows = []
    for t in THRESHOLDS:
        declined = p_top < t
        rows.append(
            {
                "threshold": t,
                "declined": float(declined.mean()),
                "successes_lost": int((declined & success_top).sum()),
                "failures_avoided": int((declined & ~success_top).sum()),
                "net": int((declined & ~success_top).sum() - (declined & success_top).sum()),
            }
        )
    return rows


def reliability_plot(path: Path, curves: dict[str, tuple[np.ndarray, np.ndarray]], title: str) -> None:
    figure = Figure(figsize=(5.5, 5))
    axes = figure.subplots()
    axes.plot([0, 1], [0, 1], color="0.6", linestyle="--", label="perfect")
    for name, (p, y) in curves.items():
        if len(p) == 0:
            continue
        index = np.minimum((p * 10).astype(int), 9)
        present = [b for b in range(10) if (index == b).any()]
        axes.plot(
            [p[index == b].mean() for b in present],
            [y[index == b].mean() for b in present],
            marker="o",
            label=f"{name} (n={len(p)})",
        )
    axes.set_xlabel("predicted p_success")
    axes.set_ylabel("executed success rate")
    axes.set_xlim(0, 1)
    axes.set_ylim(0, 1)
    axes.set_title(title)
    axes.legend(loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def fit(train_path: Path, test_path: Path | None, out: Path) -> dict[str, Any]:
    start = time.perf_counter()
    train = Trials.load(train_path)
    test = Trials.load(test_path) if test_path is not None else None
    validation = validation_objects(train.object_names)
    is_validation = train.rows_of_objects(validation)
    scorers: dict[str, dict[str, list[float]]] = {}
    report: dict[str, Any] = {"scorers": {}}
    for name in SCORERS:
        rows = train.kept[name] & ~is_validation
        if rows.sum() < 2 * MIN_BLOCK:
            continue
        knots = fit_isotonic(train.scores[name][rows], train.success[rows])
        scorers[name] = {"score": knots[0], "p_success": knots[1]}
        entry: dict[str, Any] = {"fit_trials": int(rows.sum()), "knots": len(knots[0])}
        held = train.kept[name] & is_validation
        entry["validation"] = calibration_metrics(apply(knots, train.scores[name][held]), train.success[held])
        if test is not None:
            kept = test.kept[name]
            entry["held_out_family"] = calibration_metrics(apply(knots, test.scores[name][kept]), test.success[kept])
        report["scorers"][name] = entry

    # The decline default, from the analytic calibration on the training families' top grasps.
    analytic = (scorers["analytic"]["score"], scorers["analytic"]["p_success"])
    top_val = train.top & is_validation & train.kept["analytic"]
    table = threshold_table(apply(analytic, train.scores["analytic"][top_val]), train.success[top_val])
    best = max(table, key=lambda row: (row["net"], -row["threshold"]))
    default = best["threshold"] if best["net"] > 0 else 0.0
    report["threshold_table_validation"] = table
    if test is not None:
        top_test = test.top & test.kept["analytic"]
        report["threshold_table_held_out_family"] = threshold_table(
            apply(analytic, test.scores["analytic"][top_test]), test.success[top_test]
        )
        report["held_out_family_top_success"] = float(test.success[test.top].mean()) if test.top.any() else None
        report["held_out_family_random_candidate_success"] = float(test.success[~test.top].mean())

    train_families = sorted(set(train.families.tolist()))
    test_families = sorted(set(test.families.tolist())) if test is not None else []
    calibration = {
        "name": "grasp_success",
        "version": out.name,
        "task": "grasp_success_calibration",
        "scorers": scorers,
        "default_min_p_success": default,
        "fitted_on": (
            f"{int((~is_validation).sum())} executed trials on {len(train.object_names) - len(validation)} objects "
            f"of the families {', '.join(train_families)} ({train_path.name}); validated on {len(validation)} "
            f"more objects; evaluated on the held-out families {', '.join(test_families) or '-'}"
        ),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "git_commit": git_commit(),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "calibration.json").write_text(json.dumps(calibration, indent=2) + "\n")
    if test is not None:
        curves = {
            name: (
                apply((k["score"], k["p_success"]), test.scores[name][test.kept[name]]),
                test.success[test.kept[name]],
            )
            for name, k in scorers.items()
        }
        reliability_plot(out / "reliability.png", curves, f"held-out family ({', '.join(test_families)})")
    report |= {
        "default_min_p_success": default,
        "train_families": train_families,
        "test_families": test_families,
        "seconds": round(time.perf_counter() - start, 1),
    }
    (out / "fit_report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "MODEL_CARD.md").write_text(model_card(calibration, report, train_path, test_path))
    return report


def _pct(value: float | None) -> str:
    return "-" if value is None or value != value else f"{value:.1%}"


def model_card(calibration: dict[str, Any], report: dict[str, Any], train_path: Path, test_path: Path | None) -> str:
    lines = [
        f"# grasp_success/{calibration['version']}: success calibration",
        "",
        "What a grasp's ranking score says about the chance it holds, per scorer: an isotonic map "
        "from the score to the success rate of executed grasps in the simulated Baxter cell "
        "(`models/pointnet_grasp/trials.py`: the bench's protocol, physics only). The service reads "
        "`calibration.json`; every grasp carries `p_success` from it and objects whose best grasp is "
        f"below `default_min_p_success` = {calibration['default_min_p_success']} are declined.",
        "",
        f"- data: {calibration['fitted_on']}",
        f"- command: `python -m models.grasp_success.fit --train {train_path} "
        + (f"--test {test_path} " if test_path else "")
        + "--out models/grasp_success/"
        + calibration["version"]
        + "`",
        f"- size: {sum(len(s['score']) for s in calibration['scorers'].values())} knots in all; "
        "latency: one np.interp per plan (microseconds)",
        f"- git commit: {calibration['git_commit']}",
        "",
        "| scorer | fit trials | knots | split | trials | success | mean p_success | Brier | ECE | AUC |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, entry in report["scorers"].items():
        for split in ("validation", "held_out_family"):
            m = entry.get(split)
            if not m or not m.get("trials"):
                continue
            lines.append(
                f"| {name} | {entry['fit_trials']} | {entry['knots']} | {split.replace('_', ' ')} | {m['trials']} | "
                f"{_pct(m['success_rate'])} | {_pct(m['mean_p_success'])} | {m['brier']:.3f} | {m['ece']:.3f} | "
                f"{m['auc']:.3f} |"
            )
    lines += [
        "",
        "AUC: how well the score orders success against failure (0.5 = no better than chance). "
        "ECE: expected calibration error over 10 bins. The reliability diagram on the held-out family "
        "is `reliability.png`.",
        "",
        "Declining the top grasp (the one a planner executes) below a threshold, validation objects of "
        "the training families:",
        "",
        "| threshold | declined | successes lost | failures avoided |",
        "|---:|---:|---:|---:|",
    ]
    lines += [
        f"| {r['threshold']:.2f} | {_pct(r['declined'])} | {r['successes_lost']} | {r['failures_avoided']} |"
        for r in report["threshold_table_validation"]
    ]
    if "threshold_table_held_out_family" in report:
        lines += [
            "",
            "The same on the held-out family (not used to choose):",
            "",
            "| threshold | declined | successes lost | failures avoided |",
            "|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {r['threshold']:.2f} | {_pct(r['declined'])} | {r['successes_lost']} | {r['failures_avoided']} |"
            for r in report["threshold_table_held_out_family"]
        ]
        lines += [
            "",
            f"Held-out family: the analytic top grasp succeeded {_pct(report['held_out_family_top_success'])}, "
            f"a random candidate {_pct(report['held_out_family_random_candidate_success'])}.",
        ]
    lines += [
        "",
        "Limits: the map is monotone in each scorer's score, so it changes no ranking within a scorer; "
        "it makes the scores comparable and the decline threshold meaningful. The trials are single "
        "objects in one camera view of the cell; clutter is not in them.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m models.grasp_success.fit",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--train", type=Path, required=True, help="trials of the training families (.npz)")
    parser.add_argument("--test", type=Path, default=None, help="trials of the held-out families (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="the version directory to write")
    args = parser.parse_args(argv)
    report = fit(args.train, args.test, args.out)
    print((args.out / "MODEL_CARD.md").read_text())
    print(f"default_min_p_success = {report['default_min_p_success']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
