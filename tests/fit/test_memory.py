"""coin_warp.fit.memory: the up-front estimate of a fit's memory and the refusal of what cannot fit."""

import pytest
import torch

from coin_warp.fit import memory
from coin_warp.validate import InputError
from coin_warp.warp_runtime import cuda_available


def test_the_estimate_grows_with_frames_points_and_windows():
    short, long = memory.estimate_fit_memory(1_000, "cpu"), memory.estimate_fit_memory(100_000, "cpu")
    assert memory.FIXED_BYTES < short < long
    per_frame = (long - short) / 99_000
    # about 45 KB a frame before the headroom (a CPU fit measured 44 KB: docs/errors.md)
    assert 30e3 < per_frame / memory.HEADROOM < 60e3
    with_points = memory.estimate_fit_memory(100_000, "cuda", num_points=20_000)
    assert with_points - memory.estimate_fit_memory(100_000, "cuda") == pytest.approx(
        memory.HEADROOM * 100_000 * 20_000, rel=1e-6
    )
    # a host fit keeps the visibility matrix twice (numpy and torch)
    assert memory.estimate_fit_memory(10, "cpu", num_points=1000) > memory.estimate_fit_memory(
        10, "cuda", num_points=1000
    )
    assert memory.estimate_fit_memory(100_000, "cpu", overlap=64) > long  # more windows for the same frames
    with pytest.raises(InputError, match="num_frames"):
        memory.estimate_fit_memory(0, "cpu")


def test_a_fit_larger_than_the_free_memory_is_refused_naming_frames_and_estimate(monkeypatch):
    monkeypatch.setattr(memory, "available_memory", lambda device: 2 * 2**30)
    need = memory.estimate_fit_memory(100_000, "cpu")
    with pytest.raises(
        InputError, match=r"100000 frames need about [\d.]+ GiB to fit on cpu .* but 2.0 GiB are available"
    ):
        memory.check_fit_memory(100_000, "cpu")
    assert memory.check_fit_memory(1_000, "cpu") == memory.estimate_fit_memory(1_000, "cpu") < need
    monkeypatch.setattr(memory, "available_memory", lambda device: None)  # unknown: not refused
    assert memory.check_fit_memory(10_000_000, "cpu") > 2**38


def test_the_host_memory_is_read_from_the_system():
    free = memory.available_memory("cpu")
    assert isinstance(free, int) and free > 2**20
    assert memory.check_fit_memory(100, "cpu") < free


def test_a_container_limit_caps_the_host_memory(tmp_path, monkeypatch):
    limit, usage = tmp_path / "memory.max", tmp_path / "memory.current"
    limit.write_text(f"{3 * 2**30}\n")
    usage.write_text(f"{2**30}\n")
    real_open = open

    def fake_open(path, *args, **kwargs):
        names = {"/sys/fs/cgroup/memory.max": limit, "/sys/fs/cgroup/memory.current": usage}
        return real_open(names.get(path, path), *args, **kwargs)

    monkeypatch.setattr("builtins.open", fake_open)
    assert memory._cgroup_room() == 2 * 2**30
    assert memory.available_memory("cpu") <= 2 * 2**30
    limit.write_text("max\n")
    assert memory._cgroup_room() is None


@pytest.mark.skipif(not cuda_available(), reason="no CUDA device")
def test_the_gpu_memory_is_what_torch_reports_free():
    _free, total = torch.cuda.mem_get_info()
    assert 0 < memory.available_memory("cuda") <= total
    with pytest.raises(InputError, match="frames need about"):
        memory.check_fit_memory(10**9, "cuda")


def test_the_shipped_priors_sizes_are_the_defaults():
    from coin_warp.prior import load_default_prior

    sizes = memory.prior_sizes(load_default_prior())
    assert sizes == {"window": 128, "feature_dim": 151, "width": 256, "heads": 4, "ff_width": 1024, "control_blocks": 4}
    assert memory.estimate_fit_memory(5000, "cpu", **sizes) == memory.estimate_fit_memory(5000, "cpu")
