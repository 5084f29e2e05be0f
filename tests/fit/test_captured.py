"""FitConfig.compile = "graph": the whole step captured as one CUDA graph (coin_warp.fit.captured).

The capture itself needs a GPU (tests/fit/test_compiled.py runs it against the eager fit there).
On the CPU these tests check what makes a step capturable: it waits for nothing on the host and
copies no host data to the device.
"""

from __future__ import annotations

import traceback

import numpy as np
import pytest
import torch
from torch.overrides import TorchFunctionMode

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import fitter
from coin_warp.fit.captured import CapturedStep
from coin_warp.fit.config import FitConfig, InitConfig, SDSConfig
from coin_warp.validate import InputError

# Tensor calls that wait for the device (a stream being captured refuses them)
_SYNCS = {
    torch.Tensor.item, torch.Tensor.tolist, torch.Tensor.cpu, torch.Tensor.numpy, torch.Tensor.__bool__,
    torch.Tensor.__float__, torch.Tensor.__int__, torch.Tensor.__index__, torch.Tensor.nonzero, torch.nonzero,
}  # fmt: skip
# factories that, given host data, copy it to the device on every call
_FROM_HOST = {torch.tensor, torch.as_tensor, torch.from_numpy}
# indexing by a list, a tuple of numbers or an array: the index becomes a host tensor, copied over
_INDEXING = {torch.Tensor.__getitem__, torch.Tensor.__setitem__}


def _host_index(index) -> bool:
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, (list, np.ndarray)) or (isinstance(p, tuple) and p) for p in parts)


# The diffusion schedule's range check runs on CPU index tensors only (schedule.py says why).
_CPU_ONLY = {"alpha_bar_at"}


class HostWork(TorchFunctionMode):
    """Records every host sync and every tensor built from host data that project code makes."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[str] = []

    def __torch_function__(self, func, types, args=(), kwargs=None):
        from_host = func in _FROM_HOST and args and not isinstance(args[0], torch.Tensor)
        if func in _INDEXING and len(args) > 1:
            from_host = _host_index(args[1])
        if func in _SYNCS or from_host:
            stack = traceback.extract_stack()[:-1]
            ours = [f for f in stack if "/coin_warp/" in f.filename or "/kernels/" in f.filename]
            if ours and ours[-1].name not in _CPU_ONLY:
                self.found.append(f"{getattr(func, '__name__', func)} at {ours[-1].filename}:{ours[-1].lineno}")
        return func(*args, **(kwargs or {}))


def _run(body, tiny_prior_dir):
    from coin_warp.prior import load_prior

    obs, _ = synthesize(SequenceSpec(seed=3, num_frames=40, num_points=300), body=body)
    config = FitConfig.paper(
        steps=(2, 2, 2), checkpoint_every=0, sds=SDSConfig(ddim_steps=2), init=InitConfig(denoise=True, steps=2)
    )
    run = fitter.prepare(obs, config, body, load_prior(tiny_prior_dir, device="cpu"))
    fitter.initialise(run)
    run.objective = fitter.build_objective(run)
    return run


def test_a_step_neither_waits_for_the_host_nor_copies_host_data(body, tiny_prior_dir):
    run = _run(body, tiny_prior_dir)
    for stage in run.config.stages:
        params = [p for group in stage.groups for p in run.variables.group(group)]
        optimizer = torch.optim.Adam(params, lr=0.01)
        fitter.optimisation_step(run, stage, optimizer)  # the first step builds what is built once
        draws = run.objective.draws(stage)  # outside the graph (from the fit's generator)
        watch = HostWork()
        with watch:
            optimizer.zero_grad(set_to_none=True)
            losses = run.objective(stage, draws=draws)
            sum(losses.values()).backward()
        assert "coin_sds" in losses or stage.name == "stage1"
        assert watch.found == [], f"{stage.name}: {watch.found}"


def test_the_detector_sees_host_work(body):
    watch = HostWork()
    with watch:
        from coin_warp.fit.variables import FitVariables  # noqa: F401  (nothing recorded at import)

        x = torch.zeros(3)
        torch.tensor([1.0, 2.0])  # made here, in a test file: not project code
    assert watch.found == []
    from coin_warp.fit.windows import WindowPlan

    plan = WindowPlan(10, 4, 1, (0, 3, 6), padded=False)
    with watch:
        plan.indices()  # the first call builds its table from the starts (host numbers)
        plan.indices()  # later calls read it
        bool(x.sum() > 0)
    assert len(watch.found) == 1 and "windows.py" in watch.found[0]
    from coin_warp.body.keypoints import KeypointMap

    coco = KeypointMap("coco17", body)
    coco.prepare("cpu")
    with watch:
        coco.combine(torch.zeros(2, 24, 3), torch.zeros(2, 5, 3))
    assert watch.found[1:] == []  # its joints' index is a device tensor, not a list


def test_a_window_plan_builds_its_tables_once_per_device():
    from coin_warp.fit.windows import WindowPlan, plan_windows

    plan = plan_windows(300, 128, 16)
    assert plan.indices() is plan.indices(torch.device("cpu"))
    assert plan.weights() is plan.weights("cpu", torch.float32)
    assert plan.weights(dtype=torch.float64) is not plan.weights()
    torch.testing.assert_close(plan.weights(dtype=torch.float64), plan.weights().double(), rtol=1e-6, atol=0)
    same = WindowPlan(plan.num_frames, plan.length, plan.overlap, plan.starts, plan.padded)
    assert same == plan and hash(same) == hash(plan)  # the tables are not part of the plan's value


def test_graph_mode_needs_cuda_and_a_capturable_adam():
    with pytest.raises(InputError, match="compile: 'graph' replays CUDA graphs"):
        FitConfig(compile="graph", device="cpu").check()
    p = torch.zeros(3, requires_grad=True)
    with pytest.raises(InputError, match="capturable=True"):
        CapturedStep(object(), object(), torch.optim.Adam([p], lr=0.1))
    with pytest.raises(InputError, match="optimizer"):
        CapturedStep(object(), object(), None)
    with pytest.raises(InputError, match="warmup"):
        CapturedStep(object(), object(), None, warmup=0)
    assert FitConfig(compile="graph").fingerprint() == FitConfig().fingerprint()  # how, not what


class _NoStream:
    """Stands in for a CUDA stream where the test runs the captured step's control flow on the CPU."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def wait_stream(self, other) -> None:
        pass


def _refused(self, draws):
    raise RuntimeError("Cannot copy between CPU and CUDA tensors during CUDA graph capture\nmore")


@pytest.mark.parametrize("strict", [True, False])
def test_a_step_the_capture_refuses_raises_or_falls_back_to_the_eager_steps(
    body, tiny_prior_dir, monkeypatch, caplog, strict
):
    import contextlib

    monkeypatch.setattr(torch.cuda, "Stream", _NoStream)
    monkeypatch.setattr(torch.cuda, "stream", lambda stream: contextlib.nullcontext())
    monkeypatch.setattr(torch.cuda, "current_stream", lambda device=None: _NoStream())
    monkeypatch.setattr(torch.cuda, "device", lambda device: contextlib.nullcontext())
    monkeypatch.setattr(CapturedStep, "_capture", _refused)

    def optimizer(run, stage):
        adam = torch.optim.Adam([p for g in stage.groups for p in run.variables.group(g)], lr=0.01)
        return adam

    eager_run, run = _run(body, tiny_prior_dir), _run(body, tiny_prior_dir)
    stage = run.config.stages[1]  # stage 2: COIN-SDS draws from the generator every step
    reference = optimizer(eager_run, stage)
    expected = [fitter.optimisation_step(eager_run, stage, reference) for _ in range(5)]
    adam = optimizer(run, stage)
    for group in adam.param_groups:  # as the fitter makes it for "graph" (Adam steps eagerly on the CPU)
        group["capturable"] = True
    step = CapturedStep(run, stage, adam, warmup=2, strict=strict)
    for group in adam.param_groups:
        group["capturable"] = False
    taken = [step(), step()]  # the warm-up steps
    if strict:
        with pytest.raises(RuntimeError, match="stage2's step could not be captured .*compile=eager"):
            step()
        return
    with caplog.at_level("WARNING", logger="coin_warp.fit.captured"):
        taken += [step(), step(), step()]
    assert step.failed.startswith("Cannot copy") and "could not be captured" in caplog.text
    for got, want in zip(taken, expected, strict=True):  # the refused capture's draws were drawn again
        assert got.keys() == want.keys()
        for name in want:
            torch.testing.assert_close(got[name], want[name], rtol=1e-6, atol=1e-9)


def test_auto_captures_on_cuda_only():
    assert FitConfig().compile == "auto"
    assert FitConfig(device="cuda").step_mode == "graph"
    assert FitConfig(device="cuda:1").step_mode == "graph"
    assert FitConfig(device="cpu").step_mode == "eager"
    assert FitConfig(device="cuda", compile="eager").step_mode == "eager"
    FitConfig(device="cpu").check()  # "auto" is fine anywhere


def test_auto_runs_the_denoiser_in_bf16_on_cuda_only(tiny_prior_dir, monkeypatch):
    from coin_warp.fit.fitter import _sds
    from coin_warp.prior.model import load_prior

    assert FitConfig().sds.bf16 == "auto"
    native = {"bf16": True}  # a card with bf16 units (compute capability 8+) or not
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda including_emulation=True: native["bf16"])
    assert FitConfig(device="cuda").sds_bf16 and FitConfig(device="cuda:1").sds_bf16
    assert not FitConfig(device="cpu").sds_bf16
    native["bf16"] = False  # an older card would only emulate bf16: float32 there
    assert not FitConfig(device="cuda").sds_bf16
    assert FitConfig(device="cuda", sds=SDSConfig(bf16=True)).sds_bf16  # forced
    native["bf16"] = True
    for forced in (True, False):
        for device in ("cpu", "cuda"):
            config = FitConfig(device=device, sds=SDSConfig(bf16=forced))
            config.check()
            assert config.sds_bf16 is forced
    assert FitConfig(sds=SDSConfig(bf16=False)).fingerprint() == FitConfig().fingerprint()  # how, not what
    with pytest.raises(InputError, match="sds.bf16: expected true, false or 'auto'"):
        FitConfig(sds=SDSConfig(bf16="yes")).check()
    prior = load_prior(tiny_prior_dir)
    cases = (("cuda", "coin", "auto", True), ("cpu", "coin", "auto", False),
             ("cuda", "vanilla", "auto", True), ("cuda", "vanilla", False, False))  # fmt: skip
    for device, variant, bf16, want in cases:
        config = FitConfig(device=device, sds=SDSConfig(variant=variant, ddim_steps=2, bf16=bf16))
        assert _sds(config, prior).bf16 is want  # what the fitter builds follows the resolution


def test_a_batch_step_neither_waits_for_the_host_nor_copies_host_data(body, tiny_prior_dir):
    import functools
    from types import SimpleNamespace

    from coin_warp.fit import batch
    from coin_warp.fit.captured import CapturedBatchStep

    runs = [_run(body, tiny_prior_dir), _run(body, tiny_prior_dir)]
    for stage in runs[0].config.stages:
        loops = {}
        for i, run in enumerate(runs):
            # SGD stands in for the capturable Adam, whose CPU step reads its step count on the host
            sgd = torch.optim.SGD([p for g in stage.groups for p in run.variables.group(g)], lr=0.01)
            fitter.optimisation_step(run, stage, sgd)  # the first step builds what is built once
            for group in sgd.param_groups:
                group["capturable"] = True
            loops[i] = SimpleNamespace(run=run, optimizer=sgd)
        record = functools.partial(batch._step_together, list(loops.items()), stage, batch._raise)
        step = CapturedBatchStep(loops, stage, eager=None, record=record)
        draws = step._draws_now()  # outside the graph, from each fit's generator
        watch = HostWork()
        with watch:
            losses = step._record(draws)  # what the capture records: both forwards, one backward, both updates
        assert set(losses) == {0, 1} and all(("coin_sds" in x) == (stage.name != "stage1") for x in losses.values())
        assert watch.found == [], f"{stage.name}: {watch.found}"
