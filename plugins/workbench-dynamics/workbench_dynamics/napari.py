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
from workbench.napari.model_view import show, show_model, show_polylines, to_napari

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
        self.when_changed(self.motion_file, self.load_motion, with_value=True)
        self.when_changed(self.forces_file, self.load_forces, with_value=True)
        self.when_changed(self.time, self.show_frame, with_value=True)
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
        paths = {name: to_napari([p.position for p in line_path(self.body.source, posture, name).points]) for name in lines}
        colours = np.column_stack([np.clip(share, 0, 1), np.zeros_like(share), 1 - np.clip(share, 0, 1), np.ones_like(share)])
        show_polylines(self.viewer, FORCE_LAYER, paths, colour=colours, width=2.0)


# ----------------------------------------------------------------------------------------------
# reaching: commanded motions, cones, animation export
# ----------------------------------------------------------------------------------------------
TARGET_LAYER = "reach targets"
PATH_LAYER = "effector path"


class ReachingWidget(ModelDock):
    """Play a commanded motion (COMMANDS.toml, run here by inverse kinematics) or a MOTION.csv on
    the model with its sinus cones, draw the effector's targets and path, edit the cones and
    export a screenshot or an animation.

    The animation is written frame by frame (the bones are re-posed per frame, which napari's
    keyframe animation cannot interpolate) from ``viewer.screenshot`` with imageio (GIF or MP4 by
    the file's suffix).  Points are napari ``(z, y, x)`` mm; angles degrees.
    """

    def __init__(self, napari_viewer, model_path=None):
        from magicgui.widgets import CheckBox, ComboBox, PushButton

        self.body = self.frames = None
        self.commands_file = FileEdit(label="commands", filter="*.toml")
        self.motion_file = FileEdit(label="or motion", filter="*.csv")
        self.time = Slider(label="frame", min=0, max=0, value=0)
        self.play_button = PushButton(text="Play / pause")
        self.cone = ComboBox(label="cone", choices=self._cone_choices)
        self.long_angle = FloatSpinBox(label="long half-angle (deg)", min=0.5, max=89.5, step=0.5)
        self.short_angle = FloatSpinBox(label="short half-angle (deg)", min=0.5, max=89.5, step=0.5)
        self.active = CheckBox(label="enforced by IK")
        self.turn_x = FloatSpinBox(label="turn axis about cone x (deg)", min=-90.0, max=90.0, step=1.0)
        self.turn_y = FloatSpinBox(label="turn axis about cone y (deg)", min=-90.0, max=90.0, step=1.0)
        self.turn_button = PushButton(text="Turn the cone's axis")
        self.save_as = FileEdit(label="save model as", mode="w", filter="*.json")
        self.save_button = PushButton(text="Save model")
        self.export_to = FileEdit(label="export to", mode="w", filter="*.png *.gif *.mp4")
        self.export_button = PushButton(text="Export (png: screenshot; gif/mp4: animation)")
        self.when_changed(self.commands_file, self.run_commands, with_value=True)
        self.when_changed(self.motion_file, self.load_motion, with_value=True)
        self.when_changed(self.time, self.show_frame, with_value=True)
        self.when_changed(self.cone, self._show_cone, with_value=True)
        for box in (self.long_angle, self.short_angle, self.active):
            box.changed.connect(lambda _value: self.guard(self.edit_cone))
        self.save_button.clicked.connect(lambda: self.guard(self.save))
        self.play_button.clicked.connect(self.toggle_play)
        self.turn_button.clicked.connect(lambda: self.guard(self.turn_axis, self.turn_x.value, self.turn_y.value))
        self.export_button.clicked.connect(lambda: self.guard(self.export, self.export_to.value))
        super().__init__(napari_viewer, [self.commands_file, self.motion_file, self.time, self.play_button, self.cone, self.long_angle, self.short_angle,
                                         self.active, self.turn_x, self.turn_y, self.turn_button, self.save_as, self.save_button,
                                         self.export_to, self.export_button],
                         model_path=model_path)

    def toggle_play(self, *_):
        """Play the motion on the slider at its own rate (frames dropped when drawing is
        slower), or pause it."""
        from qtpy.QtCore import QTimer

        if getattr(self, "_timer", None) is not None:
            self._timer.stop()
            self._timer = None
            return
        if self.frames is None:
            return
        time = self.frames[0]
        period_ms = max(40, int(round(1000 * (time[-1] - time[0]) / max(1, len(time) - 1))))
        self._timer = QTimer(self.native)
        self._timer.timeout.connect(self._advance)
        self._timer.start(period_ms)

    def _advance(self):
        if self.frames is None or self.time.value >= self.time.max:
            self.toggle_play()
            return
        self.time.value = self.time.value + 1

    def _cone_choices(self, _widget=None):
        return [] if self.body is None else [j.name for j in self.body.source.joints if j.cone is not None]

    # loading ----------------------------------------------------------------------------------
    def load(self, path):
        from workbench_dynamics.cli import load_body

        path = Path(path)
        if not path.is_file():
            raise WorkbenchError("no such model file", source=path)
        self.body = load_body(path, None, None, kinematic_only=True)
        self.model_dir, self.frames, self.targets = path.parent, None, None
        self.cone.reset_choices()
        self.status.value = f"{len(self.body.names)} coordinates; cones on {', '.join(self._cone_choices()) or 'no joint'}"
        self._draw(self.body.rest())
        self.viewer.dims.ndisplay = 3  # a model is seen in 3-D
        self.viewer.reset_view()

    def run_commands(self, path):
        from workbench_dynamics.commands import load_commands, run_commands

        if self.body is None or not Path(path).is_file():
            return
        warnings = []
        motion = run_commands(self.body, load_commands(path), warn=warnings.append)
        self._set_frames(motion.time, motion.values, motion.targets, motion.effector_path)
        self.status.value = f"{len(motion.time)} frames" + (f"; {warnings[0]}" if warnings else "")

    def load_motion(self, path):
        from workbench_dynamics.motion import read_motion

        if self.body is None or not Path(path).is_file():
            return
        motion = read_motion(path, self.body)
        self._set_frames(motion.time, motion.values, None, None)
        self.status.value = f"{len(motion.time)} frames, {motion.time[-1] - motion.time[0]:g} s"

    def _set_frames(self, time, values, targets, path):
        self.frames = (np.asarray(time), np.asarray(values))
        if targets is not None and np.isfinite(targets).any():
            show(self.viewer, "points", TARGET_LAYER, to_napari(targets[np.isfinite(targets).all(axis=1)]), size=2.0, face_color="lime")
        if path is not None and np.isfinite(path).all():
            show_polylines(self.viewer, PATH_LAYER, {"effector": to_napari(path)}, colour="orange", width=1.0)
        with self.time.changed.blocked():
            self.time.max, self.time.value = len(time) - 1, 0
        self.show_frame(0)

    # showing and editing ----------------------------------------------------------------------
    def show_frame(self, frame: int):
        if self.frames is not None:
            self._draw(self.frames[1][frame] * self.body.scales)

    def _draw(self, q):
        from workbench.model.kinematics import forward_kinematics

        show_model(self.viewer, self.body.source, self.model_dir, forward_kinematics(self.body.source, self.body.pose_of(q), check=False))

    def _show_cone(self, name):
        if not name:
            return
        cone = self.body.source.joint(name).cone
        for box, value in ((self.long_angle, cone.half_angles_deg[0]), (self.short_angle, cone.half_angles_deg[1]), (self.active, cone.active)):
            with box.changed.blocked():
                box.value = value

    def edit_cone(self):
        """The shown cone takes the boxes' half-angles and activity."""
        if self.body is None or not self.cone.value:
            return
        self._replace_cone(half_angles_deg=[self.long_angle.value, self.short_angle.value], active=self.active.value)

    def turn_axis(self, about_x_deg: float, about_y_deg: float):
        """Turn the shown cone's frame about its own x, then y axis (degrees): the axis moves,
        the apex stays at the joint centre."""
        from scipy.spatial.transform import Rotation

        if self.body is None or not self.cone.value:
            return
        frame = np.asarray(self.body.source.joint(self.cone.value).cone.frame, float)
        frame[:3, :3] = frame[:3, :3] @ Rotation.from_euler("xy", [about_x_deg, about_y_deg], degrees=True).as_matrix()
        self._replace_cone(frame=frame.tolist())

    def _replace_cone(self, **changes):
        """The shown cone with ``changes`` (validated as the entity), the multibody rebuilt (IK
        binds the cones when it is made) and the view redrawn."""
        from workbench.model.entities import SinusCone
        from workbench_dynamics.multibody import build_multibody

        model = self.body.source
        joint = model.joint(self.cone.value)
        try:
            cone = SinusCone.model_validate(joint.cone.model_dump() | changes)
        except ValueError as error:  # pydantic's ValidationError: one line for the status
            raise WorkbenchError(f"cone of joint {joint.name!r}: {error.errors()[0]['msg'] if hasattr(error, 'errors') else error}") from None
        joints = [j.model_copy(update={"cone": cone}) if j.name == joint.name else j for j in model.joints]
        self.body = build_multibody(model.model_copy(update={"joints": joints}), kinematic_only=True)
        if self.frames is not None:
            self.show_frame(self.time.value)
        else:
            self._draw(self.body.rest())

    def save(self):
        from workbench.model.entities import save_model

        target = Path(self.save_as.value)
        if not target.name or target.is_dir():
            raise WorkbenchError("choose a file to save the model as (save model as)")
        save_model(self.body.source, target, copy_from=self.model_dir)
        self.status.value = f"saved {target}"

    def export(self, path):
        """A screenshot (``.png``) of the shown frame, or every frame as an animation (``.gif``
        / ``.mp4``, 25 frames per second)."""
        import imageio.v3 as iio

        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".png", ".gif", ".mp4"):
            raise WorkbenchError("export needs a .png, .gif or .mp4 file name", source=path)
        if suffix == ".png":
            image = self.viewer.screenshot(canvas_only=True)
            frames = None
        else:
            if self.frames is None:
                raise WorkbenchError("no motion to animate: open commands or a motion first")
            step = max(1, int(round(len(self.frames[0]) / (self.frames[0][-1] - self.frames[0][0] or 1) / 25)))
            frames = []
            for frame in range(0, len(self.frames[0]), step):
                self.show_frame(frame)
                frames.append(self.viewer.screenshot(canvas_only=True))
        from workbench.io import atomic_path

        with atomic_path(path) as scratch:
            if frames is None:
                iio.imwrite(scratch, image, extension=suffix)
            else:
                iio.imwrite(scratch, np.stack(frames), extension=suffix, **({"duration": 40, "loop": 0} if suffix == ".gif" else {"fps": 25}))
        self.status.value = f"exported {path}"
