"""Few-landmark study of `match_landmarks`: target error and false alarms of the outlier test.

    python benchmarks/study_few_landmarks.py [--trials 500] [--model affine] [--alpha 0.01] [--seed 0]

Per condition (landmarks ``n`` in 6, 8, 10; picking noise 0.5, 1.0, 1.5 mm per axis on *both*
sides; no outlier, or one fixed point displaced by 10-20 mm in a random direction) each trial
draws a known affine (rotation up to 10 deg, scales 0.95-1.05, shear up to 0.03, shift up to
10 mm) and ``n`` landmarks uniformly in a 90 x 70 x 200 mm forearm-sized box, so that some
landmarks lie far from the rest (high leverage) as in practice.  Target error (TRE): mean
distance over 500 targets in the box between the fitted and the true transform.

Columns: median and 95th percentile TRE of ``match_landmarks`` (``ours``, the given model,
default outlier handling), of least squares on the true inliers (``LS inl``, an oracle) and on
all landmarks (``LS all``); ``ratio`` = mean TRE of ours / mean TRE of LS on the true inliers;
``false alarm`` = fraction of trials in which at least one good landmark was flagged (the
family-wise rate that ``--alpha`` bounds), with its binomial 95 % interval; ``detected`` =
fraction of outlier trials in which the outlier was flagged.  Trials are seeded per condition,
so a row does not depend on which other rows are run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from workbench.registration.matching import Landmarks, apply_matrix, fit_transform, match_landmarks

BOX = np.array([90.0, 70.0, 200.0])
COUNTS = (6, 8, 10)
NOISES = (0.5, 1.0, 1.5)


def random_affine(rng) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rotation = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(rng.uniform(0, 10))).as_matrix()
    stretch = np.diag(rng.uniform(0.95, 1.05, 3)) + np.triu(rng.uniform(-0.03, 0.03, (3, 3)), 1)
    matrix = np.eye(4)
    matrix[:3, :3] = rotation @ stretch
    matrix[:3, 3] = rng.uniform(-10, 10, 3)
    return matrix


def random_rigid(rng) -> np.ndarray:
    from scipy.linalg import polar

    matrix = random_affine(rng)
    matrix[:3, :3] = polar(matrix[:3, :3])[0]
    return matrix


def draw(rng, *, count: int, noise: float, outliers: int, model: str = "affine"):
    """One trial: truth (4 x 4), noisy moving and fixed landmarks (x, y, z) mm, the outlier
    indices and 500 target points in the moving box."""
    truth = random_affine(rng) if model == "affine" else random_rigid(rng)
    moving_true = (rng.uniform(size=(count, 3)) - 0.5) * BOX
    fixed = apply_matrix(truth, moving_true) + rng.normal(0, noise, (count, 3))
    moving = moving_true + rng.normal(0, noise, (count, 3))
    bad = rng.choice(count, outliers, replace=False)
    directions = rng.normal(size=(outliers, 3))
    fixed[bad] += directions / np.linalg.norm(directions, axis=1, keepdims=True) * rng.uniform(10, 20, (outliers, 1))
    targets = (rng.uniform(size=(500, 3)) - 0.5) * BOX
    return truth, moving, fixed, set(bad.tolist()), targets


def condition(count: int, noise: float, outliers: int, *, trials: int, model: str, alpha: float, seed: int) -> dict:
    """Run ``trials`` seeded trials of one condition; TRE arrays and flag counts."""
    rng = np.random.default_rng([seed, count, int(round(noise * 1000)), outliers])
    labels = [f"p{i}" for i in range(count)]
    tre = {"ours": [], "ls_inliers": [], "ls_all": []}
    false_alarms = detected = 0
    for _ in range(trials):
        truth, moving, fixed, bad, targets = draw(rng, count=count, noise=noise, outliers=outliers, model=model)
        true_targets = apply_matrix(truth, targets)
        keep = [i for i in range(count) if i not in bad]
        result = match_landmarks(Landmarks(labels, fixed), Landmarks(labels, moving), model=model, outlier_alpha=alpha)
        flagged = {labels.index(label) for label in result.outliers}
        false_alarms += bool(flagged - bad)
        detected += bool(bad) and bad <= flagged
        matrices = {
            "ours": result.matrix,
            "ls_inliers": fit_transform(moving[keep], fixed[keep], model=model),
            "ls_all": fit_transform(moving, fixed, model=model),
        }
        for name, matrix in matrices.items():
            tre[name].append(np.linalg.norm(apply_matrix(matrix, targets) - true_targets, axis=1).mean())
    return {"tre": {name: np.asarray(values) for name, values in tre.items()}, "false_alarms": false_alarms, "detected": detected, "trials": trials}


def wilson(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score 95 % interval of a binomial proportion."""
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=500)
    parser.add_argument("--model", default="affine", choices=["rigid", "similarity", "affine"])
    parser.add_argument("--alpha", type=float, default=0.01)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{args.model}, {args.trials} trials per row, outlier test alpha {args.alpha}; TRE mm (median / p95)")
    print("| n | noise mm | outlier | ours | LS inl | LS all | ratio | false alarm (95 % CI) | detected |")
    print("|---|---|---|---|---|---|---|---|---|")
    start = time.perf_counter()
    for count in COUNTS:
        for noise in NOISES:
            for outliers in (0, 1):
                row = condition(count, noise, outliers, trials=args.trials, model=args.model, alpha=args.alpha, seed=args.seed)
                tre = row["tre"]
                cells = [f"{np.median(tre[k]):.2f} / {np.percentile(tre[k], 95):.2f}" for k in ("ours", "ls_inliers", "ls_all")]
                low, high = wilson(row["false_alarms"], row["trials"])
                rate = f"{row['false_alarms'] / row['trials']:.3f} ({low:.3f}-{high:.3f})"
                found = f"{row['detected'] / row['trials']:.3f}" if outliers else ""
                ratio = tre["ours"].mean() / tre["ls_inliers"].mean()
                print(f"| {count} | {noise} | {'yes' if outliers else 'no'} | {' | '.join(cells)} | {ratio:.3f} | {rate} | {found} |", flush=True)
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
