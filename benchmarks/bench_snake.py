"""Discrete snake vs skimage.segmentation.active_contour on the phantom, same polygons, one run.

    python benchmarks/bench_snake.py [--seed 0] [--every 3]

Accuracy: symmetric boundary distance (px) to the phantom's ground truth, median / p90 per
tissue, for (a) the rough polygons, (b) skimage active_contour started from them (its
documented example settings on the min-max normalised, Gaussian-smoothed slice, periodic, same
number of points), (c) workbench.snake.fit on the same slice and polygon alone, (d)
workbench.segment.segment_document (3-D Sobel of the volume + neighbour reinforcement).
Speed: median time per contour of (b) and (c) over the same contours, and a 200-point contour.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import defaultdict

import numpy as np

from workbench.contours import boundary_distances, parse_document, resample_closed, perimeter
from workbench.metrics import match_contours
from workbench.phantom import make_phantom
from workbench.preprocess import grey_image
from workbench.segment import segment_document
from workbench.snake import fit, resolve_parameters


def skimage_fit(image, polygon, channel):
    from skimage.filters import gaussian
    from skimage.segmentation import active_contour

    grey = grey_image(image, channel=channel) if image.ndim == 3 else image.astype(np.float32)
    grey = (grey - grey.min()) / max(float(np.ptp(grey)), 1e-9)
    init = resample_closed(np.asarray(polygon, float), spacing=1.0)
    return active_contour(gaussian(grey, sigma=1.0), init, alpha=0.015, beta=10, gamma=0.001, boundary_condition="periodic")


def summarise(distances):
    d = np.concatenate(distances)
    return f"{np.median(d):5.2f} / {np.percentile(d, 90):5.2f}"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=3, help="use every n-th slice for the skimage comparison")
    args = parser.parse_args()
    phantom = make_phantom(args.seed)
    times = defaultdict(list)
    rows = []
    for modality, volume in (("ct", phantom.ct), ("cryo", phantom.cryo)):
        rough = parse_document(phantom.rough[modality])
        truth = parse_document(phantom.truth[modality])
        chosen = rough.model_copy(update={"contours": [c for c in rough.contours if c.slice % args.every == 1]})
        full = segment_document(volume, chosen)
        pairs = match_contours(chosen, truth)
        results = defaultdict(lambda: defaultdict(list))
        for contour, fitted_doc, (label, polygon, gt) in zip(chosen.contours, full.contours, pairs):
            image = volume.array[contour.slice]
            params = resolve_parameters(contour.preset)
            start = time.perf_counter()
            theirs = skimage_fit(image, polygon, params.channel)
            times["skimage"].append(time.perf_counter() - start)
            start = time.perf_counter()
            ours = fit(image, polygon, preset=contour.preset).points
            times["workbench"].append(time.perf_counter() - start)
            results[label]["rough"].append(boundary_distances(polygon, gt))
            results[label]["skimage"].append(boundary_distances(theirs, gt))
            results[label]["fit"].append(boundary_distances(ours, gt))
            results[label]["segment"].append(boundary_distances(fitted_doc.array(), gt))
        for label, by_method in results.items():
            rows.append((modality, label, len(by_method["fit"]), *(summarise(by_method[m]) for m in ("rough", "skimage", "fit", "segment"))))
    print(f"accuracy, boundary distance px (median / p90), phantom seed {args.seed}")
    print(f"{'modality':<8} {'tissue':<10} {'n':>3} {'rough polygon':>14} {'skimage':>14} {'snake.fit':>14} {'segment (3-D, nb)':>18}")
    for row in rows:
        print(f"{row[0]:<8} {row[1]:<10} {row[2]:>3} {row[3]:>14} {row[4]:>14} {row[5]:>14} {row[6]:>18}")
    sk, wb = statistics.median(times["skimage"]), statistics.median(times["workbench"])
    print(f"\nspeed per contour over {len(times['workbench'])} contours (median): skimage {sk * 1000:.1f} ms, "
          f"workbench {wb * 1000:.1f} ms, ratio {sk / wb:.1f}x  [target >= 20x]")
    image = disk_slice(radius=200 / (2 * np.pi))
    centre = np.array([100.0, 100.0])
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    polygon = np.column_stack([centre[0] + (31.8 + 3 * np.sin(3 * t)) * np.sin(t), centre[1] + (31.8 + 3 * np.sin(3 * t)) * np.cos(t)])
    fit(image, polygon, preset="bone")
    samples = []
    for _ in range(20):
        start = time.perf_counter()
        result = fit(image, polygon, preset="bone")
        samples.append(time.perf_counter() - start)
    print(f"200-point contour ({len(result.points)} points, perimeter {perimeter(result.points):.0f} px): "
          f"median {statistics.median(samples) * 1000:.1f} ms over 20 fits  [target <= 20 ms]")


def disk_slice(radius, shape=(200, 200), noise=3.0):
    """A blurred, noisy bright disk of the given radius (px), centred at (100, 100)."""
    from scipy.ndimage import gaussian_filter

    rows, cols = np.mgrid[: shape[0], : shape[1]]
    image = 100.0 * (np.hypot(rows - 100.0, cols - 100.0) < radius)
    return (gaussian_filter(image, 1.0) + np.random.default_rng(0).normal(0, noise, shape)).astype(np.float32)

if __name__ == "__main__":
    main()
