"""3-D Sobel: workbench.segmentation.gradient.sobel3d against three scipy.ndimage.sobel calls + magnitude.

    python benchmarks/bench_sobel.py [--shape 234 512 512] [--repeats 3]

Prints median wall times, the speed-up ratio, the ratio to a plain memory copy of the volume
(the physical floor) and peak extra memory (tracemalloc: numpy and OpenCV output buffers)
beyond input and output, as a multiple of the input size.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
import tracemalloc

import numpy as np
from scipy import ndimage

from workbench.segmentation.gradient import sobel3d


def scipy_magnitude(volume, spacing):
    parts = [ndimage.sobel(volume, axis=a, mode="nearest") / np.float32(32 * spacing[a]) for a in range(3)]
    return np.sqrt(parts[0] ** 2 + parts[1] ** 2 + parts[2] ** 2)


def timed(function, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def peak_extra(function, input_bytes, output_bytes):
    tracemalloc.start()
    tracemalloc.reset_peak()
    result = function()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del result
    return (peak - output_bytes) / input_bytes


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--shape", type=int, nargs=3, default=(234, 512, 512))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    volume = np.random.default_rng(0).random(tuple(args.shape), dtype=np.float32)
    spacing = (1.0, 0.7, 0.7)
    nbytes = volume.nbytes
    ours = lambda: sobel3d(volume, spacing=spacing, magnitude=True)  # noqa: E731
    components = lambda: sobel3d(volume, spacing=spacing)  # noqa: E731
    theirs = lambda: scipy_magnitude(volume, spacing)  # noqa: E731
    copy = lambda: volume.copy()  # noqa: E731
    for warm in (ours, components, theirs, copy):
        warm()
    np.testing.assert_allclose(ours(), theirs(), rtol=1e-4, atol=1e-5)
    t_ours, t_comp, t_scipy, t_copy = (timed(f, args.repeats) for f in (ours, components, theirs, copy))
    m_ours = peak_extra(ours, nbytes, nbytes)
    m_comp = peak_extra(components, nbytes, 3 * nbytes)
    m_scipy = peak_extra(theirs, nbytes, nbytes)
    print(f"sobel3d on {tuple(args.shape)} float32 ({nbytes / 2**20:.0f} MiB), {platform.processor() or platform.machine()}, median of {args.repeats}")
    print(f"{'method':<42} {'time s':>8} {'vs scipy':>9} {'vs copy':>8} {'extra mem':>10}")
    print(f"{'scipy.ndimage.sobel x3 + magnitude':<42} {t_scipy:>8.3f} {1.0:>8.1f}x {t_scipy / t_copy:>7.1f}x {m_scipy:>9.2f}x")
    print(f"{'workbench sobel3d(magnitude=True)':<42} {t_ours:>8.3f} {t_scipy / t_ours:>8.1f}x {t_ours / t_copy:>7.1f}x {m_ours:>9.2f}x")
    print(f"{'workbench sobel3d (3 components)':<42} {t_comp:>8.3f} {t_scipy / t_comp:>8.1f}x {t_comp / t_copy:>7.1f}x {m_comp:>9.2f}x")
    print(f"{'numpy copy (physical floor)':<42} {t_copy:>8.3f}")
    print(f"speed-up (magnitude): {t_scipy / t_ours:.1f}x  [target >= 5x]; extra memory {m_ours:.2f}x input [target <= 3x]")


if __name__ == "__main__":
    main()
