"""napari dock of the dynamics plugin: play a motion on the model, with its joint torques and the
scapulo-thoracic gap as plots, and the action lines coloured by force.

Open a model and a MOTION.csv; the dock computes the inverse dynamics (Pinocchio) once, poses
the bones at the frame the time slider shows (napari ``(z, y, x)`` mm, drawn through
:mod:`workbench.napari.model_view`), and plots the generalised forces of the coordinates the
motion names (N m) and the ST gap (mm) over time with a cursor at that frame.  An optional
FORCES.csv (``workbench model static-optimization``) colours each action line by ``F / F_max``
at the frame (the ``*_normalised.csv`` beside it; blue 0 -> red 1).  All computing is the
plugin's headless API; this module only shows it.  Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from magicgui.widgets import FileEdit, FloatSpinBox, Slider

from workbench.errors import WorkbenchError
from workbench.napari.model_dock import ModelDock
from workbench.napari.model_view import show, show_model, to_napari

FORCE_LAYER = "action line forces"


class DynamicsWidget(ModelDock):
    """Motion playback on ``napari_viewer``; ``model_path`` / ``motion_path`` open at once."""

    def __init__(self, napari_viewer, model_path=None, motion_path=None):
        from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
        from matplotlib.figure import Figure

        self.body = self.motion = self.result = self.forces = None
        self.density = FloatSpinBox(label="density kg/m^3 (0: none)", min=0.0, max=1e5, value=1100.0)
        self.motion_file = FileEdit(label="motion", filter="*.csv")
        self.forces_file = FileEdit(label="forces (optional)", filter="*.csv")
        self.time = Slider(label="frame", min=0, max=0, value=0)
        self.motion_file.changed.connect(lambda value: self.guard(self.load_motion, value))
        self.forces_file.changed.connect(lambda value: self.guard(self.load_forces, value))
        self.time.changed.connect(lambda value: self.guard(self.show_frame, value))
        super().__init__(napari_viewer, [self.density, self.motion_file, self.forces_file, self.time], model_path=model_path)
        self.figure = Figure(figsize=(4, 4), constrained_layout=True)
        self.canvas = FigureCanvasQTAgg(self.figure)
        self.native.layout().addWidget(self.canvas)
        if motion_path is not None:
            self.motion_file.value = motion_path

    # loading ----------------------------------------------------------------------------------
    def load(self, path):
        from workbench_dynamics.cli import load_body

        path = Path(path)
        if not path.is_file():
            raise WorkbenchError("no such model file", source=path)
        self.body = load_body(path, self.density.value or None, None)
        self.model_dir = path.parent
        self.status.value = f"{len(self.body.names)} coordinates; masses: " + ", ".join(f"{b} ({how})" for b, how in self.body.masses.items())
        if self.motion is not None:
            self.load_motion(self.motion_file.value)
        else:
            self._draw(self.body.rest())

    def load_motion(self, path):
        from workbench_dynamics.inverse import inverse_dynamics
        from workbench_dynamics.motion import read_motion, read_table_csv

        if self.body is None or not Path(path).is_file():
            return
        self.motion = read_motion(path, self.body)
        self.shown = read_table_csv(path)[0][1:]
        self.result = inverse_dynamics(self.body, self.motion)
        with self.time.changed.blocked():
            self.time.max, self.time.value = len(self.motion.time) - 1, 0
        self._plot()
        self.show_frame(0)
        self.status.value = f"{len(self.motion.time)} frames, {self.motion.time[-1] - self.motion.time[0]:g} s"

    def load_forces(self, path):
        from workbench_dynamics.motion import read_table_csv

        path = Path(path)
        if not path.is_file():
            return
        normalised = path.with_name(f"{path.stem}_normalised{path.suffix}")
        header, table = read_table_csv(normalised if normalised.is_file() else path)
        lines = [name for name in header[1:] if not name.startswith("residual.") and name != "criterion"]
        self.forces = (table[:, 0], lines, table[:, [header.index(n) for n in lines]])
        self.show_frame(self.time.value)

    # showing ----------------------------------------------------------------------------------
    def show_frame(self, frame: int):
        if self.motion is None:
            return
        self._draw(self.motion.values[frame] * self.body.scales)
        time = self.motion.time[frame]
        for axis in self.figure.axes:
            axis.lines[-1].set_xdata([time, time])
        self.canvas.draw_idle()
        if self.forces is not None:
            self._colour_lines(frame)

    def _draw(self, q):
        from workbench.model.kinematics import forward_kinematics

        show_model(self.viewer, self.body.source, self.model_dir, forward_kinematics(self.body.source, self.body.pose_of(q), check=False))

    def _plot(self):
        self.figure.clear()
        torques, gap = self.figure.subplots(2, 1, sharex=True)
        for name in self.shown:
            torques.plot(self.motion.time, self.result.tau[:, self.body.names.index(name)] / 1000, label=name)
        for name, values in self.result.contact_gap_mm.items():
            gap.plot(self.motion.time, values, label=f"{name} gap")
        torques.set_ylabel("N m")
        gap.set_ylabel("gap (mm)")
        gap.ticklabel_format(axis="y", useOffset=False)  # a constant gap is a flat line, not 1e-14 noise
        gap.set_xlabel("time (s)")
        torques.legend(fontsize="x-small")
        for axis in (torques, gap):
            axis.axvline(self.motion.time[0], color="black", linewidth=0.8)
        self.canvas.draw_idle()

    def _colour_lines(self, frame: int):
        from workbench.model.kinematics import forward_kinematics
        from workbench.model.paths import line_path

        times, lines, values = self.forces
        share = np.array([np.interp(self.motion.time[frame], times, values[:, i]) for i in range(len(lines))])
        posture = forward_kinematics(self.body.source, self.body.pose_of(self.motion.values[frame] * self.body.scales), check=False)
        paths = [to_napari([p.position for p in line_path(self.body.source, posture, name).points]) for name in lines]
        colours = np.column_stack([np.clip(share, 0, 1), np.zeros_like(share), 1 - np.clip(share, 0, 1), np.ones_like(share)])
        show(self.viewer, "shapes", FORCE_LAYER, paths, shape_type="path", edge_color=colours, edge_width=2.0)
