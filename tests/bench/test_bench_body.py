"""The body benchmark runs end to end and records what it measured."""

import json

from coin_warp.cli import main


def test_bench_body_quick_writes_json(tmp_path):
    out = tmp_path / "body.json"
    assert main(["bench", "body", "--device", "cpu", "--quick", "--out", str(out)]) == 0
    record = json.loads(out.read_text())
    assert record["benchmark"] == "body" and "cpu" in record["devices"]
    cases = {row["case"] for row in record["rows"]}
    assert cases == {"full mesh fwd+bwd", "joints only fwd+bwd", "joints only, no NaN check"}
    for row in record["rows"]:
        assert row["size"]["V"] == 6890 and row["ours_s"] > 0 and row["reference_s"] > 0
        assert row["speedup"] == row["reference_s"] / row["ours_s"]
