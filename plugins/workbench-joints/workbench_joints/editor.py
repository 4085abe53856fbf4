"""The joint editor's state, independent of any GUI: the model being edited, the pose the
sliders show, and the edits the buttons make (headless, testable; the napari dock widget in
:mod:`workbench_joints.napari` only wires controls to it).

Angles are degrees, lengths mm, frames 4 x 4 in ``O0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model, load_model, save_model
from workbench_joints import create_joint, set_limits


@dataclass
class JointEditor:
    """A model open for joint editing; ``pose`` holds the slider values (joint -> parameter -> value)."""

    model: Model
    model_dir: Path
    pose: dict[str, dict[str, float]] = field(default_factory=dict)

    @classmethod
    def open(cls, path) -> "JointEditor":
        path = Path(path)
        return cls(load_model(path), path.parent)

    def posture(self) -> kin.Posture:
        return kin.forward_kinematics(self.model, self.pose)

    def parameters(self, joint: str) -> list[str]:
        """The free parameters of ``joint`` (those a slider can move)."""
        return [p.name for p in self.model.joint(joint).parameters() if p.free]

    def value(self, joint: str, parameter: str) -> float:
        return self.pose.get(joint, {}).get(parameter, self.model.joint(joint).rest()[parameter])

    def move(self, joint: str, parameter: str, value: float) -> kin.Posture:
        """Set a slider; values outside the joint's limits are refused with a one-line error."""
        trial = {**self.pose, joint: {**self.pose.get(joint, {}), parameter: float(value)}}
        posture = kin.forward_kinematics(self.model, trial)
        self.pose = trial
        return posture

    def set_limit(self, joint: str, parameter: str, which: str) -> None:
        """Make the slider's current value the parameter's ``min``, ``max`` or ``rest``."""
        spec = {p.name: p for p in self.model.joint(joint).parameters()}[parameter]
        bounds = {"min": spec.min, "max": spec.max, "rest": None}
        if which not in bounds:
            raise WorkbenchError(f"limit must be min, max or rest, not {which!r}")
        value = self.value(joint, parameter)
        bounds[which] = value
        low, high = bounds["min"], bounds["max"]
        self.model = set_limits(self.model, joint=joint, parameter=parameter, min=low, max=high, rest=bounds["rest"])
        if which == "rest":  # the assembly moved to this value: the slider is at rest now
            self.pose.get(joint, {}).pop(parameter, None)

    def create(self, **joint) -> None:
        """Add a joint (see :func:`workbench_joints.create_joint`)."""
        self.model = create_joint(self.model, **joint)

    def save(self, path) -> Path:
        """Write the edited model (and its meshes) atomically to ``path``."""
        return save_model(self.model, path, copy_from=self.model_dir)
