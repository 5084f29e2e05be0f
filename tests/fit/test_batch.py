"""Several fits as one optimisation (coin_warp.fit.batch): each equals its own fit, resumes, fails alone."""

from dataclasses import replace

import numpy as np
import pytest

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit.batch import BatchItem, fit_batch
from coin_warp.fit.config import InitConfig, SDSConfig
from coin_warp.fit.fitter import FitConfig, FitResult, fit
from coin_warp.fit.methods import method_config
from coin_warp.fit.sds_term import distill_together
from coin_warp.validate import InputError

FIELDS = ("global_orient", "body_pose", "transl", "contacts", "cam_to_world", "joints")


@pytest.fixture(scope="module")
def sequences(body):
    # lengths of 1, 2 and 3 windows of the tiny prior's 32 frames (one padded), other motions and cameras
    specs = [
        SequenceSpec(seed=3, num_frames=24, num_points=300),
        SequenceSpec(seed=4, num_frames=48, num_points=300, motion="turn", camera="handheld"),
        SequenceSpec(seed=5, num_frames=64, num_points=300, camera="static"),
    ]
    return [synthesize(spec, body=body)[0] for spec in specs]


@pytest.fixture
def prior(tiny_prior_dir):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device="cpu")


def config(steps=(3, 3, 3), **kw):
    values = dict(checkpoint_every=2, sds=SDSConfig(ddim_steps=2), init=InitConfig(denoise=True, steps=3))
    values.update(kw)
    return FitConfig.paper(steps=steps, **values)


def assert_same_fit(a: FitResult, b: FitResult, tol=2e-5, atol=1e-4):
    # atol: where a parameter's gradient is near zero, Adam's normalised step turns the batch's
    # other summation order (multi-threaded BLAS over other shapes) into up to ~1e-4 (seen on 2 cores)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=max(atol, tol), rtol=tol, err_msg=name)
    assert a.scale == pytest.approx(b.scale, rel=tol)
    assert list(a.history) == list(b.history)
    for stage in a.history:
        assert len(a.history[stage]) == len(b.history[stage])
        for x, y in zip(a.history[stage], b.history[stage], strict=True):
            assert x.keys() == y.keys()
            for k in x:
                assert x[k] == pytest.approx(y[k], rel=1e-4, abs=1e-6), (stage, k)


def test_a_batch_equals_each_fit_alone(sequences, prior, body):
    cfg = config()
    alone = [fit(obs, cfg, prior=prior, body=body, progress=False) for obs in sequences]
    together = fit_batch([BatchItem(obs) for obs in sequences], cfg, prior=prior, body=body, progress=False)
    assert all(isinstance(r, FitResult) for r in together)
    for a, b in zip(alone, together, strict=True):
        assert_same_fit(a, b)


def test_the_batch_denoises_once_a_step_for_all_windows(sequences, prior, body, monkeypatch):
    from coin_warp.prior.sds import CoinSDS

    cfg = config()
    batches = []
    real = CoinSDS.pseudo_ground_truth

    def counted(self, features, *args, **kwargs):
        batches.append(features.shape[0])
        return real(self, features, *args, **kwargs)

    monkeypatch.setattr(CoinSDS, "pseudo_ground_truth", counted)
    fit_batch([BatchItem(obs) for obs in sequences], cfg, prior=prior, body=body, progress=False)
    sds_steps = sum(s.steps for s in cfg.stages if "coin_sds" in s.active_terms())
    assert sds_steps > 0
    assert batches == [1 + 2 + 3] * sds_steps  # one pass a step over every fit's windows


def test_distill_together_refuses_mixed_controls(sequences, prior, body):
    from coin_warp.fit import init as fit_init
    from coin_warp.fit.sds_term import SDSTerm
    from coin_warp.fit.windows import plan_windows
    from coin_warp.prior.sds import CoinSDS

    terms, motions = [], []
    for k, obs in enumerate(sequences[:2]):
        plan = plan_windows(obs.num_frames, prior.window, 4)
        confidence, mask = fit_init.evidence(obs, plan)
        motion = fit_init.lift(obs, body).motion()
        terms.append(SDSTerm(CoinSDS(prior, ddim_steps=2), plan, confidence, mask, fixed_control=motion if k else None))
        motions.append(motion)
    with pytest.raises(InputError, match="fixed control"):
        distill_together(terms, motions)


def test_a_batch_resumes_fits_interrupted_at_different_steps(sequences, prior, body, tmp_path):
    cfg = config()
    alone = [fit(obs, cfg, prior=prior, body=body, progress=False) for obs in sequences[:2]]

    def stop_at(stage, step):
        def callback(p):
            if (p.stage, p.step) == (stage, step):
                raise KeyboardInterrupt

        return callback

    for k, (obs, where) in enumerate(zip(sequences[:2], [(0, 1), (1, 2)], strict=True)):
        with pytest.raises(KeyboardInterrupt):
            fit(obs, cfg, prior=prior, body=body, progress=False, out_dir=tmp_path / str(k), callback=stop_at(*where))
    items = [BatchItem(obs, tmp_path / str(k), resume=True) for k, obs in enumerate(sequences[:2])]
    together = fit_batch(items, cfg, prior=prior, body=body, progress=False)
    for a, b in zip(alone, together, strict=True):
        assert_same_fit(a, b)


def test_one_failing_fit_leaves_the_batch_alone(sequences, prior, body):
    cfg = config(steps=(2, 2, 2))
    broken = synthesize(SequenceSpec(seed=6, num_frames=40, num_points=300), body=body)[0]
    broken.keypoints_2d[5, 3] = np.nan  # a non-finite observation: that fit's loss turns non-finite
    items = [BatchItem(sequences[0]), BatchItem(broken), BatchItem(sequences[1])]
    out = fit_batch(items, cfg, prior=prior, body=body, progress=False)
    assert isinstance(out[1], (FloatingPointError, InputError)), out[1]
    alone = [fit(obs, cfg, prior=prior, body=body, progress=False) for obs in (sequences[0], sequences[1])]
    # The batched denoiser rounds differently from a lone one, and Adam turns a near-zero gradient's
    # rounding into a step of up to its rate (0.01): with the anchored init (most keypoints already met)
    # one pose entry of the 1656 moves by 3e-4 to 3e-3 here, with the thread count. The broken fit
    # leaking in would move them all.
    for a, b in ((alone[0], out[0]), (alone[1], out[2])):
        for name in FIELDS:
            x, y = getattr(a, name), getattr(b, name)
            off = np.abs(x - y) > 1e-3 + 1e-3 * np.abs(y)
            assert np.isfinite(x).all() and off.mean() <= 0.005 and np.abs(x - y).max() < 0.01, name
        assert a.scale == pytest.approx(b.scale, rel=1e-3)


def test_sampling_methods_are_refused_in_a_batch(sequences, prior, body):
    cfg = method_config("guided-sampling", config())
    with pytest.raises(InputError, match="one sequence at a time"):
        fit_batch([BatchItem(sequences[0])], cfg, prior=prior, body=body, progress=False)


def test_a_batch_larger_than_the_memory_is_refused_before_any_work(sequences, prior, body, monkeypatch):
    from coin_warp.fit import memory
    from coin_warp.fit.memory import BatchTooLarge

    one = memory.estimate_fit_memory(64, "cpu", num_points=300, **memory.prior_sizes(prior))
    monkeypatch.setattr(memory, "available_memory", lambda device="cpu": one + 1000)  # the longest alone fits
    started = []
    monkeypatch.setattr("coin_warp.fit.batch._start", lambda *a: started.append(a))
    with pytest.raises(BatchTooLarge, match="3 fits of 136 frames in all need about .* fit fewer sequences"):
        fit_batch([BatchItem(obs) for obs in sequences], config(), prior=prior, body=body, progress=False)
    assert started == []


def test_fit_dataset_halves_a_group_too_large_for_the_memory(tmp_path, prior, body, monkeypatch):
    from coin_warp.data.synth.world import write_sequence
    from coin_warp.fit.memory import BatchTooLarge
    from coin_warp.run import dataset

    for k in range(3):
        write_sequence(tmp_path / "data" / f"s{k}", SequenceSpec(seed=20 + k, num_frames=24, num_points=200), body=body,
                       picture=False)  # fmt: skip
    sizes = []

    def refuse_more_than_one(items, *args, **kwargs):
        sizes.append(len(items))
        if len(items) > 1:
            raise BatchTooLarge("batch: too large (test)")
        return real(items, *args, **kwargs)

    import coin_warp.fit.batch as batch

    real = batch.fit_batch
    monkeypatch.setattr(batch, "fit_batch", refuse_more_than_one)
    rows = dataset.fit_dataset(tmp_path / "data", tmp_path / "out", config(steps=(1, 1, 1)), prior=prior, body=body,
                               progress=False, batch=3)  # fmt: skip
    assert [r["status"] for r in rows] == ["fitted"] * 3
    assert sizes == [3, 2, 1, 1, 1]  # 3 -> 2 + 1 -> (1 + 1) + 1


class _NoStream:
    """Stands in for a CUDA stream where the captured batch step's control flow runs on the CPU."""

    def __init__(self, *args, **kwargs) -> None:
        pass

    def wait_stream(self, other) -> None:
        pass


def emulate_graphs(monkeypatch) -> list:
    """The batch's captured steps on the CPU: a 'capture' keeps the step and each replay runs it on the graph's inputs.

    The control flow is the real one (warm-up, draws copied into the graph's inputs, one graph per
    stage and membership); only the recording is emulated. Returns the captures' member tuples.
    """
    import contextlib

    import torch

    from coin_warp.fit import captured

    class ReplayedStep:
        def __init__(self, step, draws) -> None:
            self.step, self.draws = step, draws

        def replay(self) -> None:  # as a real replay: fresh gradients, the update, the graph's outputs
            for optimizer in self.step._optimizers():
                optimizer.zero_grad(set_to_none=True)
            self.step._losses = self.step._record(self.draws)

    captures = []

    def capture(self, draws) -> None:
        draws = captured._map(draws, torch.Tensor.clone)
        self._draws, self._losses, self.graph = captured._tensors(draws), None, ReplayedStep(self, draws)
        captures.append((self.name, self.members))

    class CPUAdam(torch.optim.Adam):  # capturable Adam needs a GPU: the update is the same
        def __init__(self, params, lr, capturable=False) -> None:
            super().__init__(params, lr=lr)

    monkeypatch.setattr(FitConfig, "step_mode", property(lambda self: "graph"))
    monkeypatch.setattr(torch.optim, "Adam", CPUAdam)
    monkeypatch.setattr(captured, "_check", lambda optimizer, warmup: None)
    monkeypatch.setattr(captured.CapturedBatchStep, "_capture", capture)
    monkeypatch.setattr(torch.cuda, "Stream", _NoStream)
    monkeypatch.setattr(torch.cuda, "stream", lambda stream: contextlib.nullcontext())
    monkeypatch.setattr(torch.cuda, "current_stream", lambda device=None: _NoStream())
    monkeypatch.setattr(torch.cuda, "device", lambda device: contextlib.nullcontext())
    return captures


def test_a_captured_batch_step_takes_the_eager_batch_s_steps(sequences, prior, body, monkeypatch):
    cfg = config(steps=(5, 5, 5), checkpoint_every=0)
    eager = fit_batch([BatchItem(obs) for obs in sequences], cfg, prior=prior, body=body, progress=False)
    captures = emulate_graphs(monkeypatch)
    replayed = fit_batch([BatchItem(obs) for obs in sequences], cfg, prior=prior, body=body, progress=False)
    assert captures == [(f"stage{k}", (0, 1, 2)) for k in (1, 2, 3)]  # after 3 eager steps, one graph a stage
    for a, b in zip(eager, replayed, strict=True):
        assert_same_fit(a, b, tol=1e-5)


def test_a_batch_whose_membership_changes_makes_another_graph(sequences, prior, body, tmp_path, monkeypatch):
    cfg = config(steps=(7, 7, 7), checkpoint_every=1)
    alone = [fit(obs, cfg, prior=prior, body=body, progress=False) for obs in sequences[:2]]

    def stop(p):
        if (p.stage, p.step) == (1, 2):  # the second fit stops in stage 2, its checkpoint at step 2
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        fit(sequences[1], cfg, prior=prior, body=body, progress=False, out_dir=tmp_path / "1", callback=stop)
    captures = emulate_graphs(monkeypatch)
    items = [BatchItem(sequences[0], tmp_path / "0"), BatchItem(sequences[1], tmp_path / "1", resume=True)]
    together = fit_batch(items, cfg, prior=prior, body=body, progress=False)
    # stage 1: the first fit alone; stage 2: it alone for 2 steps (too few to capture), then both
    # from the resumed fit's step 2 (3 eager steps, then their own graph); stage 3: both
    assert captures == [("stage1", (0,)), ("stage2", (0, 1)), ("stage3", (0, 1))]
    for a, b in zip(alone, together, strict=True):
        assert_same_fit(a, b, tol=1e-5)


def test_a_captured_batch_on_cuda_follows_the_eager_batch(sequences, tiny_prior_dir, monkeypatch):
    import torch

    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    from coin_warp.body import load_body_model
    from coin_warp.fit.captured import CapturedBatchStep
    from coin_warp.prior import load_prior

    body, prior = load_body_model(device="cuda"), load_prior(tiny_prior_dir, device="cuda")
    cfg = config(steps=(4, 8, 8), checkpoint_every=0, device="cuda")
    items = [BatchItem(obs) for obs in sequences]
    eager = fit_batch(items, replace(cfg, compile="eager"), prior=prior, body=body, progress=False)
    captures = []
    real = CapturedBatchStep._capture

    def counted(self, draws):
        captures.append((self.name, self.members))
        return real(self, draws)

    monkeypatch.setattr(CapturedBatchStep, "_capture", counted)
    replayed = fit_batch(items, cfg, prior=prior, body=body, progress=False)  # "auto": captured on CUDA
    assert captures == [(f"stage{k}", (0, 1, 2)) for k in (1, 2, 3)]
    for a, b in zip(eager, replayed, strict=True):
        for name in ("stage1", "stage2", "stage3"):
            np.testing.assert_allclose([r["total"] for r in b.history[name]], [r["total"] for r in a.history[name]],
                                       rtol=1e-3)  # fmt: skip
        np.testing.assert_allclose(b.joints, a.joints, atol=1e-3)
        np.testing.assert_allclose(b.cam_to_world, a.cam_to_world, atol=1e-3)
