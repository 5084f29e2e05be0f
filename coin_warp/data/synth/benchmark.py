"""The fixed synthetic benchmark: an HCM-like set of sequences across motion and camera kinds.

``benchmark_specs("full")``: 24 sequences of 300-900 frames; every motion kind three times,
each with a different camera kind, every camera kind four times; fixed seeds.
``benchmark_specs("tiny")``: 8 sequences of 60 frames (one per motion kind) for tests.
``benchmark_specs("dev")``: 12 sequences of 300-450 frames with seeds of their own, for tuning
and diagnosis, so that the reported table is never the one a change was chosen on.
``write_benchmark`` writes each sequence's folder and a ``manifest.json``.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict

from tqdm.auto import tqdm

import coin_warp
from coin_warp.data.synth.cameras import CAMERA_KINDS
from coin_warp.data.synth.motions import MOTION_KINDS
from coin_warp.data.synth.world import SequenceSpec, write_sequence
from coin_warp.validate import InputError

BENCHMARK_VERSION = 1
MANIFEST_FILE = "manifest.json"
_LENGTHS = (300, 450, 600, 750, 900)


def benchmark_specs(which: str = "full") -> list[tuple[str, SequenceSpec]]:
    """(name, spec) pairs of the named set ("full", "tiny" or "dev")."""
    if which == "full":
        specs = []
        for i in range(24):
            motion = MOTION_KINDS[i % len(MOTION_KINDS)]
            # the three uses of a motion kind get cameras m, m + 4 and m + 2 (mod 6): all different
            camera = CAMERA_KINDS[(i + 2 * (i // len(MOTION_KINDS))) % len(CAMERA_KINDS)]
            spec = SequenceSpec(
                seed=1000 + i, motion=motion, camera=camera, num_frames=_LENGTHS[(3 * i) % len(_LENGTHS)]
            )
            specs.append((f"{i:02d}_{motion}_{camera}", spec))
        return specs
    if which == "tiny":
        return [
            (
                f"tiny{i}_{m}_{CAMERA_KINDS[i % len(CAMERA_KINDS)]}",
                SequenceSpec(
                    seed=i, motion=m, camera=CAMERA_KINDS[i % len(CAMERA_KINDS)], num_frames=60, num_points=2000
                ),
            )
            for i, m in enumerate(MOTION_KINDS)
        ]
    if which == "dev":
        specs = []
        for i in range(12):
            motion = MOTION_KINDS[(5 * i + 3) % len(MOTION_KINDS)]
            camera = CAMERA_KINDS[(i + 3) % len(CAMERA_KINDS)]
            spec = SequenceSpec(seed=5000 + i, motion=motion, camera=camera, num_frames=(300, 450)[i % 2])
            specs.append((f"dev{i:02d}_{motion}_{camera}", spec))
        return specs
    raise InputError(f"benchmark set: expected 'full', 'tiny' or 'dev', got {which!r}")


def write_benchmark(
    out_dir, which: str = "full", *, body=None, pictures: bool = True, only: list[str] | None = None
) -> str:
    """Write the set's sequences under ``out_dir`` and its manifest; returns the manifest's path.

    Args:
        only: names (or name prefixes) to write, for a partial set; the manifest lists those.
    """
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model()
    specs = [(n, s) for n, s in benchmark_specs(which) if only is None or any(n.startswith(o) for o in only)]
    entries = []
    for name, spec in tqdm(specs, desc=f"benchmark ({which})", unit="sequence"):
        paths = write_sequence(os.path.join(out_dir, name), spec, body=body, picture=pictures)
        entries.append({
            "name": name, "spec": asdict(spec), "folder": name,
            "files": {k: os.path.relpath(v, out_dir) for k, v in paths.items() if v},
        })  # fmt: skip
    manifest = {
        "benchmark": which, "version": BENCHMARK_VERSION, "coin_warp": coin_warp.__version__, "body": body.name,
        "sequences": entries,
    }  # fmt: skip
    path = os.path.join(out_dir, MANIFEST_FILE)
    with open(path, "w") as f:
        json.dump(manifest, f, indent=2)
    return path


def read_manifest(path) -> dict:
    """A manifest written by ``write_benchmark`` (paths inside are relative to its folder)."""
    with open(path) as f:
        return json.load(f)
