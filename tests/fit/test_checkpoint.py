"""coin_warp.fit.checkpoint: long fits' state in tensors (a small header), exact round trips.

And a clear InputError for a corrupt or truncated checkpoint file.
"""

import json
import struct

import numpy as np
import pytest
import torch

from coin_warp.fit.checkpoint import CHECKPOINT_FILE, STATE_FILE, load_checkpoint, save_checkpoint
from coin_warp.validate import InputError


def _header_bytes(path) -> int:
    """Length of a safetensors file's JSON header (its first 8 bytes, little-endian u64)."""
    with open(path, "rb") as f:
        return struct.unpack("<Q", f.read(8))[0]


def _history(records_per_stage: int, rng) -> dict:
    terms = ("l2d", "l3d", "contact", "joint_smooth", "beta", "hsr", "coin_sds")

    def record() -> dict:
        return {
            **{t: float(v) for t, v in zip(terms, rng.random(len(terms)), strict=True)},
            "total": float(rng.random()),
        }

    return {f"stage{i + 1}": [record() for _ in range(records_per_stage)] for i in range(3)}


def test_a_100000_frame_init_and_1500_history_records_save_and_load(tmp_path):
    # Before: the init and history went into the header as JSON text, past safetensors' 100 MB
    # cap from ~55k frames on ("header too large").
    rng = np.random.default_rng(0)
    T = 100_000
    init = {
        "joints": rng.standard_normal((T, 24, 3), dtype=np.float32),
        "cam_to_world": np.broadcast_to(np.eye(4, dtype=np.float32), (T, 4, 4)),
        "scale": 1.25,
    }
    history = _history(500, rng)
    state = {"stage": 2, "step": 100, "num_frames": T, "history": history, "init": init, "config": {"steps": [500] * 3}}
    tensors = {"var.transl": torch.zeros(T, 3), "rng": torch.zeros(16, dtype=torch.uint8)}
    path = save_checkpoint(tmp_path, tensors, state)
    assert _header_bytes(path) < 64_000  # the arrays and the history are tensors now
    loaded, back = load_checkpoint(tmp_path)
    assert set(loaded) == set(tensors) and loaded["var.transl"].shape == (T, 3)
    assert back["init"]["joints"].dtype == np.float32 and np.array_equal(back["init"]["joints"], init["joints"])
    assert np.array_equal(back["init"]["cam_to_world"], init["cam_to_world"]) and back["init"]["scale"] == 1.25
    assert back["history"] == history  # every float exact, every record a dict again
    assert {k: back[k] for k in ("stage", "step", "num_frames", "config")} == {
        k: state[k] for k in ("stage", "step", "num_frames", "config")
    }
    readable = json.loads((tmp_path / STATE_FILE).read_text())
    assert readable["step"] == 100 and readable["init"]["joints"]["shape"] == [T, 24, 3]
    assert (tmp_path / STATE_FILE).stat().st_size < 64_000


def test_the_fitters_lists_come_back_as_the_same_lists(tmp_path):
    # The fitter passes the init as nested lists (np.tolist): they round-trip as equal lists of
    # Python floats, while the header holds only their tensor names.
    rng = np.random.default_rng(1)
    T = 2000
    init = {"joints": rng.standard_normal((T, 24, 3)).astype(np.float32).tolist(),
            "cam_to_world": np.tile(np.eye(4), (T, 1, 1)).tolist(), "scale": 0.5}  # fmt: skip
    history = _history(40, rng)
    history["stage3"] = history["stage3"][:3]  # short: stays JSON in the header
    state = {
        "stage": 1,
        "step": 0,
        "num_frames": T,
        "history": history,
        "init": init,
        "frames": list(range(100)),
        "flags": [True] * 70,
    }
    path = save_checkpoint(tmp_path, {}, state)
    assert _header_bytes(path) < 16_000  # before: ~3 MB of JSON numbers
    _, back = load_checkpoint(tmp_path)
    assert back == state
    assert (
        type(back["init"]["joints"][0][0][0]) is float and type(back["frames"][5]) is int and back["flags"][0] is True
    )
    readable = json.loads((tmp_path / STATE_FILE).read_text())
    assert readable["history"]["stage3"] == history["stage3"]


def test_records_with_different_keys_and_tensor_values_round_trip(tmp_path):
    records = [
        {"l2d": 0.5 + i, "total": float(i)} if i % 3 else {"total": float(i), "coin_sds": -1.0} for i in range(60)
    ]
    records[7]["nan"] = float("nan")
    state = {"history": {"stage1": records}, "weights": torch.arange(100, dtype=torch.float64), "count": np.int64(3)}
    save_checkpoint(tmp_path, {}, state)
    _, back = load_checkpoint(tmp_path)
    assert [sorted(r) for r in back["history"]["stage1"]] == [sorted(r) for r in records]
    assert np.isnan(back["history"]["stage1"][7]["nan"])
    del back["history"]["stage1"][7]["nan"], records[7]["nan"]
    assert back["history"]["stage1"] == records
    assert torch.equal(back["weights"], state["weights"]) and back["count"] == 3 and type(back["count"]) is int


def test_state_tensor_names_and_the_marker_key_are_reserved(tmp_path):
    with pytest.raises(InputError, match="hold the state"):
        save_checkpoint(tmp_path, {"state/init": torch.zeros(1)}, {})
    with pytest.raises(InputError, match="reserved"):
        save_checkpoint(tmp_path, {}, {"x": {"__checkpoint_tensor__": "y"}})
    with pytest.raises(InputError, match="dtype"):
        save_checkpoint(tmp_path, {}, {"x": np.array(["a", "b"])})


def _good_checkpoint(folder):
    save_checkpoint(
        folder, {"var.transl": torch.ones(500, 3)}, {"stage": 0, "init": {"joints": np.zeros((500, 24, 3))}}
    )
    return folder / CHECKPOINT_FILE


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage", "header_bitflip", "no_state"])
def test_a_corrupt_checkpoint_is_an_input_error_naming_the_file(tmp_path, damage):
    path = _good_checkpoint(tmp_path)
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "garbage":
        path.write_bytes(b"not a checkpoint at all" * 10)
    elif damage == "header_bitflip":
        at = data.index(b"stage")  # inside the JSON header: an unescaped quote ends its string
        path.write_bytes(data[:at] + b'"\xff' + data[at + 2 :])
    else:
        from safetensors.torch import save_file

        save_file({"x": torch.zeros(3)}, str(path))
    with pytest.raises(InputError, match=str(path)):
        load_checkpoint(tmp_path)


def test_no_checkpoint_is_none(tmp_path):
    assert load_checkpoint(tmp_path) is None


def test_the_generator_state_comes_back_or_is_reseeded_from_another_device(caplog):
    from coin_warp.fit.fitter import fit_generator, restore_generator

    a = fit_generator("cpu", 3)
    assert a.device.type == "cpu"
    torch.rand(5, generator=a)
    saved = a.get_state()
    expected = torch.rand(5, generator=a)
    b = fit_generator("cpu", 0)
    restore_generator(b, saved, 0, {"stage": 1, "step": 7})
    assert torch.equal(torch.rand(5, generator=b), expected)  # the same stream goes on
    # a GPU generator's state (seed and offset, 16 bytes) cannot continue a CPU stream
    c, d = fit_generator("cpu", 0), fit_generator("cpu", 0)
    with caplog.at_level("WARNING"):
        restore_generator(c, torch.zeros(16, dtype=torch.uint8), 3, {"stage": 1, "step": 7})
        restore_generator(d, torch.zeros(16, dtype=torch.uint8), 3, {"stage": 1, "step": 7})
    assert "another kind of device" in caplog.text
    fresh = torch.rand(5, generator=fit_generator("cpu", 3))
    draws = torch.rand(5, generator=c)
    assert torch.equal(draws, torch.rand(5, generator=d))  # reseeded the same way each time
    assert not torch.equal(draws, fresh)  # from the step reached, not the run's first draws again
