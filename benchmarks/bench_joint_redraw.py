"""Redraw latency of the Joints dock: a slider step -> the moved bones, frames and action lines in
their layers ("draw"), and until the canvas has also been repainted ("+ paint", software OpenGL
under Xvfb here), on the upper-limb template (24 bones, 231 354 triangles, 34 action lines).

    xvfb-run -a python benchmarks/bench_joint_redraw.py [--repeats 10] [--joint UH --parameter theta_u]

The dock is opened from its npe2 manifest as the Plugins menu opens it, in the 3-D view.  Each
repeat sets the slider to the next of ``--repeats`` values across the parameter's range.  Target
(issue 17): <= 100 ms.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--joint", default="UH")
    parser.add_argument("--parameter", default="theta_u")
    args = parser.parse_args()

    import napari
    from qtpy.QtWidgets import QApplication

    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb

    with tempfile.TemporaryDirectory() as folder:
        model, meshes = upper_limb()
        path = save_model(model, Path(folder) / "model.json", meshes=meshes)
        viewer = napari.Viewer(show=True)
        viewer.dims.ndisplay = 3
        _, widget = viewer.window.add_plugin_dock_widget("workbench-joints", "Joints")
        widget.path.value = path
        widget.joint.value, widget.parameter.value = args.joint, args.parameter
        QApplication.processEvents()
        spec = {p.name: p for p in model.joint(args.joint).parameters()}[args.parameter]
        draw, painted = [], []
        for value in np.linspace(spec.min, spec.max, args.repeats + 1)[1:]:
            start = time.perf_counter()
            widget.slider.value = float(value)
            draw.append(time.perf_counter() - start)
            QApplication.processEvents()
            painted.append(time.perf_counter() - start)
        viewer.close()
    print(f"{args.joint}.{args.parameter}, {args.repeats} slider steps: draw median {1000 * statistics.median(draw):.0f} ms "
          f"(max {1000 * max(draw):.0f}), + paint median {1000 * statistics.median(painted):.0f} ms (max {1000 * max(painted):.0f})")


if __name__ == "__main__":
    main()
