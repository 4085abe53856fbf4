"""The dynamics dock opened from the Plugins menu in a shown viewer (Xvfb), driven by key
events on its time slider: the bones follow the motion, the plots are the inverse dynamics, the
action lines take the colours of their forces."""

import numpy as np
import pytest
from support import gui_unavailable

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))
pytest.importorskip("pinocchio")


@pytest.fixture
def arm(tmp_path):
    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb
    from workbench_dynamics.motion import minimum_jerk, write_table_csv

    model, meshes = upper_limb()
    path = save_model(model, tmp_path / "arm" / "model.json", meshes=meshes)
    time, values = minimum_jerk([-10.0], [-100.0], 1.0, rate_hz=10)
    motion = write_table_csv(tmp_path / "flexion.csv", ["time", "UH.theta_u"], np.column_stack([time, values]))
    return path, motion


def test_the_dock_plays_a_motion_with_its_torques_and_forces(make_napari_viewer, qtbot, arm, tmp_path):
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QSlider

    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model
    from workbench_dynamics.inverse import inverse_dynamics
    from workbench_dynamics.motion import read_motion, write_table_csv

    model_path, motion_path = arm
    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-dynamics", "Dynamics")
    assert type(widget).__name__ == "DynamicsWidget"
    widget.path.value = model_path
    widget.motion_file.value = motion_path
    assert widget.time.max == 10 and not widget.status.value.startswith("error")

    slider = widget.time.native.findChild(QSlider)
    slider.setFocus()
    for _ in range(4):
        qtbot.keyClick(slider, Qt.Key.Key_Right)
    assert widget.time.value == 4
    model = load_model(model_path)
    angle = read_motion(motion_path, widget.body).column("UH.theta_u")[4]
    frame = kin.forward_kinematics(model, {"UH": {"theta_u": angle}}).bones["ulna"]
    import trimesh

    mesh = trimesh.load(model_path.parent / model.bone("ulna").mesh, force="mesh")
    expected = (frame[:3, :3] @ mesh.vertices.T).T + frame[:3, 3]
    np.testing.assert_allclose(np.asarray(viewer.layers["bone ulna"].data[0])[:, ::-1], expected, atol=1e-6)

    torques = inverse_dynamics(widget.body, widget.motion).tau[:, widget.body.names.index("UH.theta_u")] / 1000
    plotted = widget.figure.axes[0].lines[0].get_ydata()
    np.testing.assert_allclose(plotted, torques)
    assert widget.figure.axes[0].lines[-1].get_xdata()[0] == pytest.approx(widget.motion.time[4])

    lines = [line.name for line in model.action_lines]
    shares = np.linspace(0, 1, len(lines))
    write_table_csv(tmp_path / "forces_normalised.csv", ["time", *lines], np.array([[0.0, *shares], [1.0, *shares]]))
    (tmp_path / "forces.csv").write_text("time\n0\n")
    widget.forces_file.value = tmp_path / "forces.csv"
    forces = viewer.layers["action line forces"]
    colours, owners = np.asarray(forces.edge_color), np.asarray(forces.features["line"])
    assert list(dict.fromkeys(owners)) == lines
    for line, share in zip(lines, shares):  # every segment of a line: red = F / F_max, blue = 1 - F / F_max
        np.testing.assert_allclose(colours[owners == line][:, [0, 2]], np.tile([share, 1 - share], ((owners == line).sum(), 1)), atol=1e-6)
