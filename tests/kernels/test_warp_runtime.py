"""coin_warp.warp_runtime: torch devices map to Warp's, a bare "cuda" included."""

import pytest
import torch

from coin_warp.warp_runtime import cuda_available, warp_device


def test_cpu_maps_to_warps_cpu():
    assert warp_device("cpu").is_cpu
    assert warp_device(torch.device("cpu")).is_cpu


@pytest.mark.skipif(not cuda_available(), reason="no CUDA device")
def test_a_bare_cuda_is_torchs_current_gpu():
    # torch.device("cuda") has no index; Warp 1.19 indexed its device list with it unchecked
    current = torch.cuda.current_device()
    assert warp_device("cuda") == warp_device(f"cuda:{current}")
    assert warp_device(torch.device("cuda")).ordinal == current
