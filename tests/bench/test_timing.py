"""The benchmarks' timer: how many calls it makes and what it divides by (no timing asserted)."""

from coin_warp.bench.common import median_time


def _counter():
    calls = []
    return calls, lambda: calls.append(None)


def test_batches_calls_per_repeat_and_reports_per_call_time():
    calls, fn = _counter()
    per_call = median_time(fn, "cpu", warmup=1, repeats=3, batch_s=10.0, max_batch=5)
    assert len(calls) == 1 + 1 + 3 * 5  # warm-up, the calibrating call, 3 repeats of 5
    assert 0.0 < per_call < 0.1


def test_one_call_per_repeat_without_a_batch_time():
    calls, fn = _counter()
    median_time(fn, "cpu", warmup=2, repeats=4, batch_s=0)
    assert len(calls) == 2 + 1 + 4
