"""The motion representation H the prior sees: features, canonical frame, normalisation, windows."""

from coin_warp.motion.canonical import CanonicalFrame, canonicalise, uncanonicalise
from coin_warp.motion.layout import FEATURE_DIM, LOWER_BODY_JOINTS, feature_mask, joint_slice
from coin_warp.motion.normalize import FeatureNormalizer
from coin_warp.motion.representation import MotionParams, pack_motion, unpack_motion
from coin_warp.motion.windows import FrameBank, corpus_windows

__all__ = [
    "CanonicalFrame",
    "FEATURE_DIM",
    "FeatureNormalizer",
    "LOWER_BODY_JOINTS",
    "MotionParams",
    "FrameBank",
    "canonicalise",
    "corpus_windows",
    "feature_mask",
    "joint_slice",
    "pack_motion",
    "uncanonicalise",
    "unpack_motion",
]
