"""Replay a pure tensor function as CUDA graphs, one graph per input signature.

A fitting step calls the same short PyTorch loops again and again with new values in tensors
of the same shapes: COIN-SDS's ten controlled DDIM steps are ~2000 small kernel launches each
evaluation, and on a GPU their cost is the host's launch overhead, not the GPU's work. A CUDA
graph records the launches once and replays them with one call. ``GraphedFunction`` does the
bookkeeping: static input buffers per signature (shapes, dtypes, device), warm-up on a side
stream before capture (so lazily created tables and cuBLAS workspaces exist before
recording), copy-in, replay, and a copy of the output (the next replay overwrites the static
one).

The function must be pure and graph-safe: tensors in, one tensor out, no host
synchronisation (no ``.item()``, no data-dependent Python branches, no CPU tensors inside),
no autograd (call it under ``torch.no_grad``), and the same launches for the same shapes.
Anything else it reads (module weights) is baked in by address: ``key`` lets the caller add
what must trigger a fresh capture (e.g. the parameters' storage addresses after a ``.to()``).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import torch

from coin_warp.validate import InputError


class GraphedFunction:
    """``fn(*tensors) -> tensor`` run eagerly on the CPU and replayed as CUDA graphs on CUDA.

    Args:
        fn: the pure function (see the module's notes).
        warmup: eager calls on a side stream before each capture.
        max_graphs: captures kept; past it the oldest is dropped (each holds its buffers).
    """

    def __init__(self, fn: Callable[..., torch.Tensor], *, warmup: int = 2, max_graphs: int = 8) -> None:
        if warmup < 1:
            raise InputError(f"warmup: expected at least 1 eager call before capture, got {warmup}")
        self.fn = fn
        self.warmup = warmup
        self.max_graphs = max_graphs
        self._graphs: dict[Hashable, tuple[torch.cuda.CUDAGraph, list[torch.Tensor], torch.Tensor]] = {}
        self.captures = 0  # how many graphs were recorded (tests and benchmarks read it)

    def __call__(self, *inputs: torch.Tensor, key: Hashable = None) -> torch.Tensor:
        """``fn(*inputs)``: eager on the CPU; on CUDA, a replay of the graph captured for this signature and ``key``."""
        if not inputs or not all(isinstance(x, torch.Tensor) for x in inputs):
            raise InputError("inputs: expected one or more torch.Tensors")
        devices = {x.device for x in inputs}
        if len(devices) != 1:
            raise InputError(f"inputs: expected tensors on one device, got {sorted(map(str, devices))}")
        device = devices.pop()
        if device.type != "cuda":
            return self.fn(*inputs)
        signature = (key, device, tuple((tuple(x.shape), x.dtype) for x in inputs))
        entry = self._graphs.get(signature)
        if entry is None:
            entry = self._capture(inputs)
            if len(self._graphs) >= self.max_graphs:
                self._graphs.pop(next(iter(self._graphs)))
            self._graphs[signature] = entry
        graph, static_inputs, static_output = entry
        for buffer, x in zip(static_inputs, inputs, strict=False):
            buffer.copy_(x)
        graph.replay()
        return static_output.clone()

    def _capture(self, inputs: tuple[torch.Tensor, ...]):
        static_inputs = [x.detach().clone() for x in inputs]
        side = torch.cuda.Stream(device=static_inputs[0].device)
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(self.warmup):
                self.fn(*static_inputs)
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            static_output = self.fn(*static_inputs)
        if not isinstance(static_output, torch.Tensor):
            raise InputError(f"fn: expected it to return one tensor, got {type(static_output).__name__}")
        self.captures += 1
        return graph, static_inputs, static_output
