"""The COIN-SDS benchmark: on the CPU it says why it times nothing; on CUDA it times both sides."""

import json

import pytest
import torch

from coin_warp.bench.sds import windows_for
from coin_warp.cli import main


def test_windows_cover_the_sequence_with_16_frames_of_overlap():
    assert [windows_for(t) for t in (50, 128, 129, 240, 241, 1024)] == [1, 1, 2, 2, 3, 9]


def test_on_the_cpu_it_writes_an_empty_record_and_says_why(tmp_path, capsys):
    out = tmp_path / "sds.json"
    assert main(["bench", "sds", "--device", "cpu", "--quick", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["rows"] == []
    assert "only on CUDA" in capsys.readouterr().out


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_on_cuda_both_sides_are_timed(tmp_path):
    out = tmp_path / "sds.json"
    assert main(["bench", "sds", "--device", "cuda", "--quick", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {r["case"] for r in rows} == {"pseudo_gt (10 DDIM steps)", "coin_sds call"}
    assert all(r["ours_s"] > 0 and r["reference_s"] > 0 and r["size"]["windows"] == 2 for r in rows)
