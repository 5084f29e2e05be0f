"""Fitting a dataset on a Ray cluster: ``fit-dataset --ray [ADDRESS]`` and ``eval --ray [ADDRESS]``.

The same work as coin_warp.run.dataset, spread over Ray workers: one fit per (sequence, run),
where a run is one configuration fitted into its own folder (``fit-dataset``: one; ``eval``:
one per method). The driver (this process) decides which sequences need a fit with the local
runner's own rule (``dataset.earlier_row``: finished ones are skipped, recorded failures too
unless ``retry_failed``, interrupted ones resume), hands the rest to a pool of workers and
writes each run's summary.json / summary.csv as rows come back, with the local runner's
``write_summary``.

A worker is a Ray actor holding the body model and the prior of its device, loaded once; it
fits one sequence at a time with ``dataset.fit_recorded``, writing that sequence's folder
itself (the same files as the local runner), so the output folder must be storage that every
node sees. Each worker asks Ray for one CPU, plus ``gpus_per_fit`` GPUs for a CUDA fit (a
fraction lets several fits share a GPU); the pool has as many workers as the cluster holds
such slots (at most one per fit).

A worker whose process dies (killed, out of host memory) is restarted by Ray and its fit
retried, up to ``MAX_RETRIES`` times; the retried fit resumes from the checkpoint the dead
one left, as any interrupted fit does. A fit that fails for good is recorded with its error
and the others go on.

With no address (and no ``RAY_ADDRESS``), a Ray instance with this machine's CPUs and GPUs
is started for the run and stopped after it; with one, the run joins that cluster.
"""

from __future__ import annotations

import os
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from tqdm.auto import tqdm

from coin_warp.run import dataset
from coin_warp.validate import InputError

INSTALL_HINT = 'pip install "coin-warp[ray]"'
MAX_RETRIES = 2  # restarts of a dead worker, and retries of the fit it was running
# For the test of worker crashes: "NAME=LOG" makes the worker fitting sequence NAME append
# "<pid> <stage>" to the file LOG at every step, and exit abruptly (as a killed process does)
# at the first step of the second stage -- once, the first time LOG holds no "exit" line.
CRASH_TEST_ENV = "COIN_WARP_TEST_KILL_WORKER"


@dataclass(frozen=True)
class Run:
    """One configuration fitted over every sequence, into its own folder.

    Attributes:
        out: the folder of its sequence folders and summary.json / summary.csv.
        config: the FitConfig of its fits.
        label: a name for its progress lines (eval: the method), empty for none.
    """

    out: Path
    config: object
    label: str = ""


@dataclass(frozen=True)
class _Job:
    run: int  # index into the runs
    path: Path  # the sequence's observations.npz
    name: str  # the sequence's name (its folder below the root)


def import_ray():
    """The ``ray`` module, or an InputError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(f"--ray: Ray is not installed (expected the optional extra: {INSTALL_HINT})") from None
    return ray


def fit_resources(device: str, gpus_per_fit: float | None) -> dict:
    """The Ray resources one fit asks for: a CPU, and ``gpus_per_fit`` (default 1) GPUs on CUDA."""
    if not str(device).startswith("cuda"):
        if gpus_per_fit is not None:
            raise InputError(f"--gpus-per-fit: applies to CUDA fits, the device is {device}")
        return {"num_cpus": 1, "num_gpus": 0}
    gpus = 1.0 if gpus_per_fit is None else float(gpus_per_fit)
    if not gpus > 0 or (gpus > 1 and not gpus.is_integer()):
        raise InputError(f"--gpus-per-fit: expected a fraction in (0, 1] or a whole number of GPUs, got {gpus_per_fit}")
    return {"num_cpus": 1, "num_gpus": gpus}


def fit_runs(
    root, runs: list[Run], *, address: str | None = None, prior_path=None, gpus_per_fit: float | None = None,
    retry_failed: bool = False, progress: bool = True,
) -> list[list[dict]]:  # fmt: skip
    """Fit every sequence below ``root`` for every run on Ray; returns each run's rows, in sequence order.

    Args:
        root: folder searched (recursively) for observations.npz files.
        runs: the configurations and their output folders (all of one device).
        address: a Ray cluster to join ("" or None: ``RAY_ADDRESS``, else a local instance).
        prior_path: a trained prior's folder each worker loads (None: the shipped prior).
        gpus_per_fit: GPUs one CUDA fit asks for (default 1; 0.25: four fits share a GPU).
        retry_failed: fit again the sequences whose earlier failure is recorded.
        progress: a line per finished sequence and a bar over all fits.
    """
    root = Path(root)
    sequences = dataset.find_sequences(root)
    ray = import_ray()
    devices = {str(run.config.device) for run in runs}
    if len(devices) != 1:
        raise InputError(f"runs: expected one device for all, got {sorted(devices)}")
    request = fit_resources(devices.pop(), gpus_per_fit)
    names = [dataset.sequence_name(root, path) for path in sequences]
    rows: list[dict[str, dict]] = [{} for _ in runs]
    jobs: deque[_Job] = deque()
    for index, run in enumerate(runs):
        Path(run.out).mkdir(parents=True, exist_ok=True)
        for path, name in zip(sequences, names, strict=True):
            row = dataset.earlier_row(path, name, Path(run.out) / name, retry_failed=retry_failed)
            if row is None:
                jobs.append(_Job(index, path, name))
            else:
                rows[index][name] = row
        _write(rows[index], names, run)
    if jobs:
        with _connected(ray, address):
            _fit_on_workers(ray, jobs, runs, rows, names, request, prior_path, progress)
    return [[r[name] for name in names if name in r] for r in rows]


@contextmanager
def _connected(ray, address: str | None):
    """Connected to a Ray cluster for the block: an existing connection, the one named, or a local one."""
    if ray.is_initialized():  # a caller's own connection: theirs to end
        yield
        return
    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address)
    else:
        import torch

        ray.init(num_cpus=os.cpu_count(), num_gpus=torch.cuda.device_count(), include_dashboard=False)
    try:
        yield
    finally:
        ray.shutdown()


def _fit_on_workers(ray, jobs: deque, runs, rows, names, request: dict, prior_path, progress: bool) -> None:
    """Hand ``jobs`` to a pool of workers, one at a time each, recording each row as it comes back."""
    slots = fit_slots(ray.cluster_resources(), request)
    worker_class = ray.remote(max_restarts=MAX_RETRIES, max_task_retries=MAX_RETRIES)(FitWorker)
    device = str(runs[0].config.device)
    prior_path = None if prior_path is None else os.fspath(prior_path)

    def new_worker():
        return worker_class.options(**request).remote(device, prior_path)

    configs = [ray.put(run.config) for run in runs]  # sent once, not with every fit
    idle = [new_worker() for _ in range(min(slots, len(jobs)))]
    running: dict = {}  # the fit's ObjectRef -> (worker, job)
    total = sum(len(r) for r in rows) + len(jobs)
    failed = sum(r["status"] in ("failed", "failed before") for run_rows in rows for r in run_rows.values())
    bar = tqdm(total=total, initial=total - len(jobs), desc="fit dataset (ray)", unit="fit", disable=not progress)
    try:
        while jobs or running:
            while jobs and idle:
                worker, job = idle.pop(), jobs.popleft()
                target = os.fspath(Path(runs[job.run].out) / job.name)
                running[worker.fit.remote(os.fspath(job.path), job.name, target, configs[job.run])] = (worker, job)
            bar.set_postfix_str(f"running {len(running)}, failed {failed}")
            (ready, *_), _ = ray.wait(list(running), num_returns=1)
            worker, job = running.pop(ready)
            try:
                row = ray.get(ready)
                idle.append(worker)
            except Exception as error:  # the worker died more often than it may be retried
                row = dataset.failure_row(job.path, job.name, Path(runs[job.run].out) / job.name, error)
                idle.append(new_worker())
            rows[job.run][job.name] = row
            _write(rows[job.run], names, runs[job.run])
            failed += row["status"] == "failed"
            bar.update(1)
            if progress:
                tqdm.write(_line(runs[job.run].label, row))
    finally:
        bar.close()


def fit_slots(resources: dict, request: dict) -> int:
    """How many fits asking for ``request`` the cluster's ``resources`` hold at once."""
    slots = int(resources.get("CPU", 0) // request["num_cpus"])
    if request["num_gpus"]:
        gpus = resources.get("GPU", 0)
        slots = min(slots, int(gpus / request["num_gpus"] + 1e-9))
        if slots == 0:
            raise InputError(f"--gpus-per-fit: a fit asks for {request['num_gpus']} GPU, the Ray cluster has {gpus}")
    if slots == 0:
        raise InputError("--ray: the Ray cluster has no CPU for a fit")
    return slots


def _write(rows: dict[str, dict], names: list[str], run: Run) -> None:
    """The run's summary files, its rows in the sequences' order (the local runner's order)."""
    dataset.write_summary([rows[name] for name in names if name in rows], Path(run.out))


def _line(label: str, row: dict) -> str:
    """One finished fit as a progress line: its sequence, status, time or error."""
    what = f"{label}/{row['sequence']}" if label else row["sequence"]
    if row["status"] == "failed":
        return f"{what}: failed: {row['error_type']}: {row['error']}"
    return f"{what}: {row['status']} in {row.get('seconds', 0):.1f} s"


class FitWorker:
    """A Ray actor's state: the body model and prior of its device, loaded once, and its fits.

    Args:
        device: "cpu" or "cuda" (under Ray, "cuda" is the GPU Ray gave this worker).
        prior_path: a trained prior's folder, or None for the shipped prior.
    """

    def __init__(self, device: str, prior_path: str | None):
        from coin_warp.body import load_body_model
        from coin_warp.prior import load_default_prior, load_prior

        self.body = load_body_model(device=device)
        self.prior = load_prior(prior_path, device=device) if prior_path else load_default_prior(device=device)

    def fit(self, observations_path: str, name: str, target: str, config) -> dict:
        """Fit one sequence into ``target`` (its row, as the local runner makes it)."""
        return dataset.fit_recorded(
            Path(observations_path), name, Path(target), config, prior=self.prior, body=self.body,
            callback=_crash_test_hook(name),
        )  # fmt: skip


def _crash_test_hook(name: str):
    """The fitter callback of CRASH_TEST_ENV for sequence ``name``, or None (the normal case)."""
    spec = os.environ.get(CRASH_TEST_ENV, "")
    wanted, _, log_path = spec.partition("=")
    if not spec or wanted != name:
        return None
    log_file = Path(log_path)
    exited = log_file.is_file() and "exit" in log_file.read_text().split()

    def hook(step) -> None:
        with open(log_file, "a") as f:
            f.write(f"{os.getpid()} {step.stage}\n")
            if step.stage == 1 and not exited:
                f.write("exit\n")
                f.flush()
                os._exit(1)

    return hook


__all__ = ["CRASH_TEST_ENV", "INSTALL_HINT", "MAX_RETRIES", "Run", "fit_resources", "fit_runs", "import_ray"]
