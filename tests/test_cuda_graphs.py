"""GraphedFunction: eager on the CPU; on CUDA, replays that behave like the eager call.

A replay equals the eager call, reads new input values, returns a fresh tensor, and captures
anew for a new signature or key.
"""

from __future__ import annotations

import pytest
import torch

from coin_warp.cuda_graphs import GraphedFunction
from coin_warp.validate import InputError


def blend(a: torch.Tensor, b: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    # a gather by a device index tensor and a few elementwise ops: the kind of step COIN-SDS replays
    table = torch.linspace(0.0, 1.0, 11, device=a.device, dtype=a.dtype)
    w = table[index].reshape(-1, 1)
    return (w * a + (1 - w) * b).tanh() @ b.T


def inputs(device, rows=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    a, b = torch.randn(rows, 5, generator=g), torch.randn(rows, 5, generator=g)
    index = torch.randint(0, 11, (rows,), generator=g)
    return a.to(device), b.to(device), index.to(device)


def test_on_the_cpu_it_is_the_function_itself():
    graphed = GraphedFunction(blend)
    args = inputs("cpu")
    assert torch.equal(graphed(*args), blend(*args)) and graphed.captures == 0


def test_bad_arguments_are_named():
    with pytest.raises(InputError, match="inputs"):
        GraphedFunction(blend)()
    with pytest.raises(InputError, match="inputs"):
        GraphedFunction(blend)(torch.zeros(2), 3.0)
    with pytest.raises(InputError, match="warmup"):
        GraphedFunction(blend, warmup=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_on_cuda_replays_equal_eager_calls_with_each_call_s_values():
    graphed = GraphedFunction(blend)
    outputs = []
    for seed in range(3):
        args = inputs("cuda", seed=seed)
        out = graphed(*args)
        torch.testing.assert_close(out, blend(*args), rtol=1e-5, atol=1e-6)
        outputs.append(out)
    assert graphed.captures == 1  # one signature: captured once, replayed three times
    # each call's result is its own tensor, not the graph's buffer the next replay overwrites
    assert not torch.equal(outputs[0], outputs[1])
    torch.testing.assert_close(outputs[0], blend(*inputs("cuda", seed=0)), rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_a_new_shape_or_key_captures_a_new_graph_and_old_ones_are_dropped_past_the_limit():
    graphed = GraphedFunction(blend, max_graphs=2)
    graphed(*inputs("cuda", rows=3))
    graphed(*inputs("cuda", rows=4))
    assert graphed.captures == 2
    args = inputs("cuda", rows=4, seed=5)
    torch.testing.assert_close(graphed(*args, key="other"), blend(*args), rtol=1e-5, atol=1e-6)
    assert graphed.captures == 3 and len(graphed._graphs) == 2
    graphed(*inputs("cuda", rows=3))  # the first capture was dropped: recorded again
    assert graphed.captures == 4
