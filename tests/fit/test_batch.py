"""Several fits as one optimisation (coin_warp.fit.batch): each equals its own fit, resumes, fails alone."""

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


def assert_same_fit(a: FitResult, b: FitResult, tol=2e-5):
    for name in FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=tol, rtol=tol, err_msg=name)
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
    # one pose entry of the 1656 moves by 3e-4 here. The broken fit leaking in would move them all.
    assert_same_fit(alone[0], out[0], tol=1e-3)
    assert_same_fit(alone[1], out[2], tol=1e-3)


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
