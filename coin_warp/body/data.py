"""The content of an SMPL-format body model file, as plain numpy arrays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coin_warp.body import skeleton
from coin_warp.validate import InputError


@dataclass(frozen=True)
class BodyModelData:
    """SMPL-format arrays (the keys of an official SMPL ``.pkl``), float64 unless said.

    v_template: (V, 3) rest vertices [m]          faces: (F, 3) int64 triangles
    shapedirs: (V, 3, B) shape directions [m]      posedirs: (V, 3, 207) pose correctives [m]
    J_regressor: (J, V) joints from vertices       weights: (V, J) skinning weights
    parents: (J,) int64 kinematic tree, -1 at the root
    """

    v_template: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    name: str = "body"

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_vertices(self) -> int:
        """V, the template's vertex count."""
        return self.v_template.shape[0]

    @property
    def num_betas(self) -> int:
        """B, the number of shape directions."""
        return self.shapedirs.shape[2]

    def validate(self) -> None:
        """Raise InputError naming the first field that is not SMPL-shaped or not finite."""
        V = self.v_template.shape[0] if self.v_template.ndim == 2 else -1
        J = skeleton.NUM_JOINTS
        expected = {
            "v_template": (V, 3),
            "shapedirs": (V, 3, None),
            "posedirs": (V, 3, skeleton.NUM_POSE_FEATURES),
            "J_regressor": (J, V),
            "weights": (V, J),
            "parents": (J,),
            "faces": (None, 3),
        }
        for field, shape in expected.items():
            arr = getattr(self, field)
            seen = tuple(arr.shape)
            if (
                V < 0
                or len(seen) != len(shape)
                or any(s is not None and s != d for s, d in zip(shape, seen, strict=True))
            ):
                text = "(" + ", ".join("V" if s == V else ("*" if s is None else str(s)) for s in shape) + ")"
                raise InputError(f"{self.name}: field '{field}' expected shape {text} with V = {V}, got {seen}")
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise InputError(f"{self.name}: field '{field}' holds non-finite values")
        if self.faces.min() < 0 or self.faces.max() >= V:
            raise InputError(f"{self.name}: field 'faces' indexes vertices outside [0, {V})")
        if self.parents[0] != -1 or any(not (0 <= p < j) for j, p in enumerate(self.parents[1:], 1)):
            raise InputError(f"{self.name}: field 'parents' must have -1 at the root and each parent before its child")
