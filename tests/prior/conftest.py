"""Fixtures of the prior's tests: smooth synthetic clips (no corpus needed) and one torch thread."""

from __future__ import annotations

import types

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    yield


def smooth_clip(rng: np.random.Generator, frames: int) -> types.SimpleNamespace:
    """A walking-like clip: periodic leg and arm swing, a slow turn, forward travel, contacts."""
    t = np.arange(frames) / 30.0
    freq, phase, turn, speed = (
        rng.uniform(1.5, 2.5),
        rng.uniform(0, 2 * np.pi),
        rng.uniform(-0.4, 0.4),
        rng.uniform(0.5, 1.5),
    )
    swing = np.sin(2 * np.pi * freq * t / 2 + phase)
    body = np.zeros((frames, 23, 3))
    body[:, 0, 0], body[:, 1, 0] = 0.5 * swing, -0.5 * swing  # hips
    body[:, 3, 0], body[:, 4, 0] = 0.4 * (1 + swing), 0.4 * (1 - swing)  # knees
    body[:, 15, 2], body[:, 16, 2] = -1.2 + 0.2 * swing, 1.2 + 0.2 * swing  # shoulders down
    yaw = rng.uniform(-np.pi, np.pi) + turn * t
    go = np.stack([np.zeros_like(t), yaw, np.zeros_like(t)], 1)
    heading = np.stack([np.sin(yaw), np.zeros_like(t), np.cos(yaw)], 1)
    transl = np.cumsum(heading * speed / 30.0, axis=0) + rng.normal(size=3) * [2, 0, 2]
    transl[:, 1] = 0.02 * np.abs(swing)
    contacts = np.stack([swing > 0, swing < 0, swing > 0, swing < 0], 1).astype(np.float32)
    return types.SimpleNamespace(
        global_orient=go.astype(np.float32),
        body_pose=(body + rng.normal(size=body.shape) * 0.01).astype(np.float32),
        transl=transl.astype(np.float32),
        contacts=contacts,
        betas=np.zeros(10, np.float32),
        fps=30.0,
        kind="walk",
    )


@pytest.fixture(scope="session")
def clips():
    rng = np.random.default_rng(0)
    return [smooth_clip(rng, 64) for _ in range(8)]
