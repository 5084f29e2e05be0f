"""The recorded-launch fast path: later launches see new pointers, shapes, strides and numbers.

This file is also the canary for Warp upgrades: kernels/launching.py builds its launches from
Warp's private launch layout (``warp._src.types.array_t`` descriptors, the parameter block of a
recorded ``wp.Launch``), so pyproject.toml bounds ``warp-lang`` below its next minor version.
Before raising that bound, run these tests with the new Warp on the CPU and on CUDA.
"""

from __future__ import annotations

import threading
from typing import Any

import pytest
import torch
import warp as wp

from coin_warp.kernels.launching import element_kinds, launch


@wp.kernel
def _axpy_rows(x: wp.array2d(dtype=Any), a: Any, offset: int, out: wp.array2d(dtype=Any)):
    i, j = wp.tid()
    out[i, j] = a * x[i, j] + type(a)(offset)


@wp.kernel
def _rotate(R: wp.array(dtype=Any), v: wp.array(dtype=Any), out: wp.array(dtype=Any)):
    i = wp.tid()
    out[i] = R[i] * v[i]


@wp.kernel
def _write_even(x: wp.array(dtype=Any), out: wp.array(dtype=Any), out_index: wp.array(dtype=wp.int32)):
    # a kernel with a bug of the kind NaN pre-filling exists to catch: odd entries never written
    i = wp.tid()
    if i % 2 == 0:
        out[i] = x[i]
        out_index[i] = i


@wp.kernel
def _count_into(x: wp.array(dtype=Any), total: wp.array(dtype=Any)):
    wp.atomic_add(total, 0, x[wp.tid()])


element_kinds(_rotate, R="m", v="v", out="v")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_repeated_launches_follow_their_arguments(device, dtype):
    g = torch.Generator().manual_seed(0)
    for step in range(4):
        x = torch.randn(5, 7, generator=g, dtype=dtype).to(device)
        if step == 2:  # a strided view (a transposed copy's transpose) with the same shape
            x = torch.randn(7, 5, generator=g, dtype=dtype).to(device).t()
        out = torch.empty(5, 7, dtype=dtype, device=device)
        a, offset = 0.5 + step, step - 1
        launch(_axpy_rows, (5, 7), inputs=[x, a, offset], outputs=[out], like=x)
        torch.testing.assert_close(out, a * x + offset)


def test_new_grid_and_vector_kinds(device):
    g = torch.Generator().manual_seed(1)
    for n in (3, 8, 3):
        R = torch.linalg.qr(torch.randn(n, 3, 3, generator=g))[0].contiguous().to(device)
        v = torch.randn(n, 3, generator=g).to(device)
        out = torch.empty(n, 3, device=device)
        launch(_rotate, n, inputs=[R, v], outputs=[out], like=v)
        torch.testing.assert_close(out, (R @ v[..., None])[..., 0])


def test_wrong_dimensions_are_refused(device):
    x = torch.zeros(4, device=device)
    with pytest.raises(RuntimeError, match="expects 2 dimension"):
        launch(_axpy_rows, (4, 1), inputs=[x, 1.0, 0], outputs=[torch.zeros(4, 1, device=device)], like=x)
    R = torch.zeros(2, 3, 3, device=device)
    v = torch.zeros(2, 3, device=device)
    launch(_rotate, 2, inputs=[R, v], outputs=[torch.zeros(2, 3, device=device)], like=v)
    with pytest.raises(RuntimeError, match="packed"):  # a column-major mat33 would be read transposed
        launch(_rotate, 2, inputs=[R.transpose(1, 2), v], outputs=[torch.zeros(2, 3, device=device)], like=v)


def test_threads_launch_independently(device):
    # Each thread has its own recorded launches: concurrent callers never share a parameter block.
    errors: list[BaseException] = []

    def work(seed: int) -> None:
        try:
            g = torch.Generator().manual_seed(seed)
            for _ in range(20):
                x = torch.randn(16, 4, generator=g).to(device)
                out = torch.empty_like(x)
                launch(_axpy_rows, (16, 4), inputs=[x, float(seed), seed], outputs=[out], like=x)
                torch.testing.assert_close(out, seed * x + seed)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=work, args=(s,)) for s in (1, 2, 3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors


def test_a_loss_kernel_runs_first_in_a_fresh_process(device):
    # The loss modules must initialise Warp themselves (the body kernels used to do it for them).
    import subprocess
    import sys

    code = (
        "import torch\n"
        "from coin_warp.kernels.contact import contact_loss\n"
        f"j = torch.randn(4, 24, 3, device='{device}', requires_grad=True)\n"
        f"contact_loss(j, torch.ones(4, 4, device='{device}')).backward()\n"
        "print('ok', bool(torch.isfinite(j.grad).all()))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "ok True" in done.stdout, done.stderr[-2000:]


def test_block_size_spreads_small_grids_over_the_multiprocessors(monkeypatch):
    from coin_warp.kernels import launching

    monkeypatch.setattr(launching, "_multiprocessors", lambda device: 132)
    cuda = torch.device("cuda")
    assert launching._block_dim(1024, cuda) == 32  # a thread per frame: 32 blocks, not 4
    assert launching._block_dim(24 * 1024, cuda) == 128  # (frame, joint): 192 blocks
    assert launching._block_dim(1024 * 6890, cuda) == 256  # per vertex: Warp's default
    assert launching._block_dim(1, cuda) == 32


def test_tests_run_with_nan_filled_outputs():
    # tests/kernels/conftest.py switches it on for every test here
    from coin_warp.kernels import launching

    assert launching.FILL_OUTPUTS_WITH_NAN


def test_an_element_a_kernel_never_writes_comes_back_nan(device):
    x = torch.arange(6.0, device=device)
    out = torch.zeros(6, device=device)  # zeros on entry would hide the bug without the fill
    index = torch.zeros(6, dtype=torch.int32, device=device)
    launch(_write_even, 6, inputs=[x], outputs=[out, index], like=x)
    assert torch.equal(out[0::2], x[0::2]) and torch.isnan(out[1::2]).all()
    assert torch.equal(index[0::2].cpu(), torch.tensor([0, 2, 4], dtype=torch.int32))
    assert (index[1::2] == torch.iinfo(torch.int32).min).all()


def test_accumulators_are_never_prefilled(device):
    x = torch.ones(8, device=device)
    total = torch.zeros(1, device=device)
    launch(_count_into, 8, inputs=[x], accumulators=[total], like=x)
    assert total.item() == 8.0


def test_outputs_are_left_alone_at_run_time(device, monkeypatch):
    from coin_warp.kernels import launching

    monkeypatch.setattr(launching, "FILL_OUTPUTS_WITH_NAN", False)
    x = torch.arange(6.0, device=device)
    out = torch.zeros(6, device=device)
    launch(_write_even, 6, inputs=[x], outputs=[out, torch.zeros(6, dtype=torch.int32, device=device)], like=x)
    assert torch.equal(out[1::2], torch.zeros(3, device=device))  # no fill launch when off
