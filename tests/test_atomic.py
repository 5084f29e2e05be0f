"""coin_warp.atomic: an output file appears whole or not at all."""

import json

import pytest

from coin_warp.atomic import atomic_path, write_json


def test_written_files_replace_the_target_and_failed_ones_leave_it_alone(tmp_path):
    target = tmp_path / "out.json"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".json" and tmp != target
        tmp.write_text("first")
    assert target.read_text() == "first"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("the writer failed")
    assert target.read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]


def test_no_hidden_file_is_left_when_the_writer_adds_its_own_suffix(tmp_path):
    # np.savez appends ".npz" to a name without it: before, the temporary ".x.tmp.npz" stayed
    # behind (hidden) while the rename of ".x.tmp" failed.
    import numpy as np

    with pytest.raises(FileNotFoundError, match="temporary name"):
        with atomic_path(tmp_path / "bundle") as tmp:
            np.savez(tmp, x=np.zeros(3))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("stop", [KeyboardInterrupt, MemoryError, OSError])
def test_no_hidden_file_is_left_after_any_failure(tmp_path, stop):
    with pytest.raises(stop):
        with atomic_path(tmp_path / "result.npz") as tmp:
            tmp.write_bytes(b"half")
            raise stop()
    assert list(tmp_path.iterdir()) == []


def test_a_failed_rename_leaves_no_hidden_file(tmp_path):
    (tmp_path / "out.json").mkdir()  # a folder where the file should go: the rename fails
    with pytest.raises(OSError):
        with atomic_path(tmp_path / "out.json") as tmp:
            tmp.write_text("{}")
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_a_missing_folder_is_named_not_the_temporary_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=f"no folder {tmp_path / 'nowhere'}"):
        with atomic_path(tmp_path / "nowhere" / "x.npz"):
            pass


def test_two_writers_of_one_file_get_different_temporary_names(tmp_path):
    with atomic_path(tmp_path / "a.csv") as first, atomic_path(tmp_path / "a.csv") as second:
        assert first != second and first.name.startswith(".a.csv.") and second.suffix == ".csv"
        first.write_text("1")
        second.write_text("2")
    assert (tmp_path / "a.csv").read_text() == "1"  # the outer block finishes last
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"]


def test_write_json_makes_the_folder_and_leaves_no_temporary_file(tmp_path):
    path = write_json(tmp_path / "new" / "report.json", {"a": [1, 2.5], "b": None})
    assert json.loads(path.read_text()) == {"a": [1, 2.5], "b": None}
    assert [p.name for p in path.parent.iterdir()] == ["report.json"]
    # a value JSON cannot hold fails before anything replaces the old file
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})
    assert json.loads(path.read_text())["a"] == [1, 2.5] and len(list(path.parent.iterdir())) == 1
