"""Registration: components labelled in different modalities put into one space.

* :mod:`.matching` -- landmark matching (rigid / similarity / affine, robust to outliers), landmark
  and transform files (points ``(x, y, z)`` mm, ITK/LPS)
* :mod:`.refine` -- intensity refinement of a landmark fit (Mattes mutual information, SimpleITK)
* :mod:`.transforms` -- a transform applied to meshes, landmarks and volumes
* :mod:`.assemble` -- every modality's surfaces gathered into one model folder (``assembly.json``)

Imports the core, segmentation, surfaces and synthetic only.
"""

from workbench.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "matching": ["Landmarks", "read_landmarks", "write_landmarks", "match_landmarks", "MatchResult", "fit_transform", "read_transform", "apply_matrix"],
    "refine": ["match_and_refine", "refine_mutual_information", "Refinement"],
    "transforms": ["transform_mesh", "transform_landmarks", "transform_volume", "apply_to_files", "check_reflection"],
    "assemble": ["Component", "components_from", "assemble_model", "read_assembly"],
})
