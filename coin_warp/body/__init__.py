"""SMPL-format body models: loading, the built-in stand-in body, the differentiable model."""

from coin_warp.body.data import BodyModelData
from coin_warp.body.loader import load_body_data, load_body_model
from coin_warp.body.model import BodyModel, BodyOutput

__all__ = ["BodyModel", "BodyModelData", "BodyOutput", "load_body_data", "load_body_model"]
