"""The topological musculoskeletal model (issue 6): entities (:mod:`.entities`), kinematics
(:mod:`.kinematics`), bone-surface geometry (:mod:`.geometry`), the upper-limb template
(:mod:`.template`), exports (:mod:`.export`) and the ``workbench model`` commands (:mod:`.cli`).
Coordinates are millimetres in the absolute frame ``O0``, angles degrees; see
:mod:`workbench.model.entities` for the conventions.

The entity classes are importable from here (loaded on first use, so the command line starts
without numpy/pydantic).
"""

_ENTITIES = ("FORMAT", "ActionLine", "Attachment", "Bone", "Ellipsoid", "Joint", "Model", "Muscle", "Musculotendon", "Parameter",
             "RigidBody", "SinusCone", "Skin", "check_integrity", "load_model", "parse_model", "save_model")
__all__ = list(_ENTITIES)


def __getattr__(name):
    if name in _ENTITIES:
        from workbench.model import entities

        return getattr(entities, name)
    raise AttributeError(f"module 'workbench.model' has no attribute {name!r}")
