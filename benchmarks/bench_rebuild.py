"""The GUI's "Rebuild surfaces" after editing one contour of the phantom: incremental (the panel's
:class:`~workbench.surfaces.reconstruct.SurfaceCache`) against a rebuild from scratch.

The phantom stack of ``bench_reconstruct.py`` (5 truth labels on 256 x 256 x 24, 0.375 mm
pixels).  One contour -- of ``--label``, on the first slice whose contour lies strictly inside the
label's bounding box (so the label's grid stays) -- is shrunk by 2 % about its centre, as a
user's nudge would, and the panel's worker (:func:`workbench.napari.surfaces.rebuild_steps`)
runs again: first the raw surfaces, which the panel shows as soon as they exist ("shown"), then
finishing and the quality report of the changed labels (:func:`~workbench.napari.surfaces.build_surfaces`
is both).  Compared in the same run with what a user without the cache would wait for: the
from-scratch rebuild, and marching cubes on the stacked masks of all labels (the fastest usual
route, ``bench_reconstruct.py``).  Raw surfaces
(edge 0, the panel's "edge mm (0 raw)") and remeshed ones (``--edge-length``).  The napari layer
update after the worker returns is not included (see ``bench_gui_latency.py`` for the canvas).
Also timed: the reconstruction alone (raw meshes, no finishing or quality report).
Target (issue 19): <= 300 ms until the edited surface is shown.

    python benchmarks/bench_rebuild.py [--label flexors] [--edge-length 1.0] [--repeats 3] [--gui | --gui-only]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def edited(document, label):
    """``document`` with one contour of ``label`` shrunk by 2 % about its centre, and its slice."""
    contours = [c for c in document.contours if c.label == label]
    points = np.concatenate([c.array() for c in contours])
    low, high = points.min(axis=0), points.max(axis=0)
    inside = [
        (i, c) for i, c in enumerate(document.contours)
        if c.label == label and (c.array().min(axis=0) > low).all() and (c.array().max(axis=0) < high).all()
    ]
    k, contour = inside[0]
    array = contour.array()
    centre = array.mean(axis=0)
    moved = contour.model_copy(update={"points": (centre + 0.98 * (array - centre)).tolist()})
    return document.model_copy(update={"contours": document.contours[:k] + [moved] + document.contours[k + 1:]}), contour.slice


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="flexors")
    parser.add_argument("--edge-length", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gui", action="store_true", help="also time the panel in a real napari viewer (needs a display: xvfb-run -a)")
    parser.add_argument("--gui-only", action="store_true", help="time only the panel in a real napari viewer")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_reconstruct import phantom_stack, rasterised_marching_cubes

    from workbench.napari.surfaces import build_surfaces, raw_surfaces, surface_layer_tuples
    from workbench.surfaces.reconstruct import SurfaceCache, reconstruct

    document, _ = phantom_stack()
    changed, slice_ = edited(document, args.label)
    print(f"phantom: {len(document.labels())} labels, {len(document.contours)} contours; editing {args.label!r} on slice {slice_}")
    if args.gui_only:
        return gui_rebuild(document, changed, repeats=args.repeats)
    steps = []
    for _ in range(args.repeats):
        cache = SurfaceCache()
        reconstruct(document, cache=cache)
        start = time.perf_counter()
        reconstruct(changed, cache=cache)
        steps.append(time.perf_counter() - start)
    print(f"reconstruct alone (raw meshes, no finish or quality report) after the edit, with the cache: {1000 * statistics.median(steps):.0f} ms")
    shown, masks = [], []
    for _ in range(args.repeats):
        cache = SurfaceCache()
        build_surfaces(document, edge_length=0.0, cache=cache)
        start = time.perf_counter()
        surface_layer_tuples(raw_surfaces(changed, cache=cache))  # the panel's first phase, up to napari's layer data
        shown.append(time.perf_counter() - start)
        start = time.perf_counter()
        {label: rasterised_marching_cubes(changed, label) for label in changed.labels()}
        masks.append(time.perf_counter() - start)
    ms, ratio = 1000 * statistics.median(shown), statistics.median(masks) / statistics.median(shown)
    print(f"edited surfaces shown (raw, with the cache, as layer data): {ms:.0f} ms; masks + MC from scratch {statistics.median(masks):.2f} s ({ratio:.1f}x)")
    if args.gui:
        gui_rebuild(document, changed, repeats=args.repeats)
    for edge in (0.0, args.edge_length):
        cold, warm, scratch = [], [], []
        for _ in range(args.repeats):
            cache = SurfaceCache()
            start = time.perf_counter()
            build_surfaces(document, edge_length=edge, cache=cache)
            cold.append(time.perf_counter() - start)
            start = time.perf_counter()
            built, _, _ = build_surfaces(changed, edge_length=edge, cache=cache)
            warm.append(time.perf_counter() - start)
            start = time.perf_counter()
            fresh, _, _ = build_surfaces(changed, edge_length=edge)
            scratch.append(time.perf_counter() - start)
            assert all(np.array_equal(built[label].mesh.faces, fresh[label].mesh.faces) for label in fresh)
        print(
            f"edge {edge:g} mm: first build {statistics.median(cold):.2f} s; after the edit: incremental "
            f"{1000 * statistics.median(warm):.0f} ms, from scratch {statistics.median(scratch):.2f} s (median of {args.repeats})"
        )


def gui_rebuild(document, changed, *, repeats):
    """The panel itself in a shown napari viewer: from *Rebuild surfaces* after the edit to the
    raw surfaces in their layers with the canvas repainted, and to the finished ones."""
    import napari
    from qtpy.QtCore import QEventLoop
    from qtpy.QtWidgets import QApplication
    from vispy.gloo import gl

    from workbench.napari.surfaces import SurfacesPanel

    current = {"document": document}
    viewer = napari.Viewer(show=True)
    viewer.dims.ndisplay = 3
    panel = SurfacesPanel(viewer, lambda: current["document"])
    panel.edge_length.value = 0.0
    shown, finished, layer_update = [], [], []
    show_raw = panel._show_raw

    def timed_show_raw(surfaces):
        start = time.perf_counter()
        show_raw(surfaces)
        layer_update.append(time.perf_counter() - start)

    panel._show_raw = timed_show_raw

    canvas = viewer.window._qt_viewer.canvas.native

    def run(target):
        current["document"] = target
        marks = {}
        start = time.perf_counter()
        worker = panel.rebuild()
        worker.yielded.connect(lambda _: marks.setdefault("shown", time.perf_counter()))
        # the GUI thread waits in Qt's event loop, as in the application (a processEvents/sleep
        # spin instead takes the GIL from the worker every few ms: ~40 ms more per rebuild)
        loop = QEventLoop()
        worker.finished.connect(loop.quit)
        if not panel.button.enabled:  # enabled again when the worker has finished
            loop.exec()
        QApplication.processEvents()
        done = time.perf_counter()
        canvas.repaint()  # the paint after the layers' update, finished before the next rebuild
        canvas.makeCurrent()
        gl.glFinish()  # (software OpenGL here: a frame still rasterising would take the CPU from the next rebuild)
        return marks.get("shown", done) - start, done - start

    for _ in range(repeats):
        run(document)
        first, done = run(changed)
        shown.append(first)
        finished.append(done)
    print(f"GUI panel (napari, raw edge 0): edited surface in its layer {1000 * statistics.median(shown):.0f} ms; "
          f"(of which the layers' update {1000 * statistics.median(layer_update[1::2]):.0f} ms); "
          f"report and all layers done {1000 * statistics.median(finished):.0f} ms (median of {repeats})")
    viewer.close()


if __name__ == "__main__":
    main()
