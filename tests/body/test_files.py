"""SMPL-format model files: the restricted unpickler, the reader's layouts and errors, the writers.

And smplx loading what we write (against our own torch forward).
"""

from __future__ import annotations

import argparse
import builtins
import codecs
import contextlib
import copyreg
import dataclasses
import importlib.util
import io
import os
import pickle
import subprocess
import sys
import types

import numpy as np
import pytest
import torch

from coin_warp.body import BodyModel, BodyModelData, skeleton
from coin_warp.body import cli as body_cli
from coin_warp.body.files import (
    ROOT_PARENT_UINT32,
    read_body_arrays,
    read_body_file,
    resolve_body_path,
    write_body_file,
    write_body_npz,
    write_body_pkl,
)
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.validate import InputError

HAVE_BUILTIN = importlib.util.find_spec("coin_warp.body.builtin") is not None
NO_BUILTIN = "coin_warp.body.builtin (the built-in body) is not merged into this branch"


# ---------------------------------------------------------------- fixtures of our own
def random_body_data(
    seed: int = 0, num_vertices: int = 300, num_faces: int = 596, num_betas: int = 10, name: str = "random"
) -> BodyModelData:
    """A random but valid SMPL-format body.

    Vertices around the rest joints, normalised skinning weights, a joint regressor whose rows
    sum to 1, SMPL's kinematic tree.
    """
    rng = np.random.default_rng(seed)
    V, J = num_vertices, skeleton.NUM_JOINTS
    owner = rng.integers(0, J, V)
    v_template = skeleton.REST_JOINTS[owner] + rng.normal(0.0, 0.05, (V, 3))
    weights = rng.random((V, J)) ** 4
    weights[np.arange(V), owner] += 1.0
    weights /= weights.sum(1, keepdims=True)
    J_regressor = np.zeros((J, V))
    for j in range(J):
        ids = rng.choice(V, 8, replace=False)
        J_regressor[j, ids] = rng.random(8) + 0.1
    J_regressor /= J_regressor.sum(1, keepdims=True)
    return BodyModelData(
        v_template=v_template,
        faces=rng.integers(0, V, (num_faces, 3)),
        shapedirs=rng.normal(0.0, 0.01, (V, 3, num_betas)),
        posedirs=rng.normal(0.0, 0.002, (V, 3, skeleton.NUM_POSE_FEATURES)),
        J_regressor=J_regressor,
        weights=weights,
        parents=skeleton.PARENTS.copy(),
        name=name,
    )


def smpl_dict(data: BodyModelData) -> dict:
    """The keys of an official SMPL .pkl, with SMPL's dtypes (uint32 faces, uint32 root parent)."""
    return {
        "v_template": data.v_template,
        "f": data.faces.astype(np.uint32),
        "shapedirs": data.shapedirs,
        "posedirs": data.posedirs,
        "J_regressor": data.J_regressor,
        "weights": data.weights,
        "kintree_table": np.stack(
            [np.where(data.parents < 0, ROOT_PARENT_UINT32, data.parents), np.arange(skeleton.NUM_JOINTS)]
        ).astype(np.uint32),
        "bs_style": "lbs",
    }


def assert_same_body(read: BodyModelData, expected: BodyModelData) -> None:
    for field in ("v_template", "faces", "shapedirs", "posedirs", "J_regressor", "weights", "parents"):
        got, want = getattr(read, field), getattr(expected, field)
        assert got.dtype == (np.int64 if field in ("faces", "parents") else np.float64), field
        np.testing.assert_array_equal(got, want, err_msg=field)


@contextlib.contextmanager
def fake_modules(monkeypatch: pytest.MonkeyPatch, classes: dict[str, list[type]]):
    """Register throwaway modules (e.g. 'chumpy.ch' holding a class Ch) for one block.

    Pickle then writes their classes under those names; they are gone again when the block ends.
    """
    fakes = {}
    with monkeypatch.context() as patch:
        for module_name, module_classes in classes.items():
            parts = module_name.split(".")
            for depth in range(1, len(parts)):  # parent packages pickle imports first
                parent = ".".join(parts[:depth])
                if parent not in sys.modules and importlib.util.find_spec(parent) is None:
                    fakes[parent] = types.ModuleType(parent)
                    patch.setitem(sys.modules, parent, fakes[parent])
            fakes[module_name] = module = types.ModuleType(module_name)
            for cls in module_classes:
                cls.__module__, cls.__qualname__ = module_name, cls.__name__
                setattr(module, cls.__name__, cls)
            patch.setitem(sys.modules, module_name, module)
        yield
    assert all(sys.modules.get(name) is not fake for name, fake in fakes.items())


class Python2StylePickler(pickle._Pickler):
    """Writes pickles as Python 2 did.

    Bytes and text as Python-2 ``str`` (STRING / BINSTRING opcodes, which Python 3 reads back
    as latin-1 text) and numpy's globals under ``numpy.core``.
    """

    dispatch = dict(pickle._Pickler.dispatch)

    def save_py2_str(self, obj: bytes | str) -> None:
        data = obj.encode("latin1") if isinstance(obj, str) else obj
        if self.proto == 0:
            self.write(pickle.STRING + b"'" + codecs.escape_encode(data)[0] + b"'\n")
        elif len(data) < 256:
            self.write(pickle.SHORT_BINSTRING + bytes([len(data)]) + data)
        else:
            self.write(pickle.BINSTRING + len(data).to_bytes(4, "little") + data)
        self.memoize(obj)

    dispatch[bytes] = dispatch[str] = save_py2_str

    def save_global(self, obj, name=None) -> None:
        module = getattr(obj, "__module__", "")
        if module.startswith("numpy._core"):
            name = name or obj.__qualname__
            self.write(pickle.GLOBAL + f"{module.replace('numpy._core', 'numpy.core')}\n{name}\n".encode())
            self.memoize(obj)
        else:
            super().save_global(obj, name)


def chumpy_like_pickle(data: BodyModelData, protocol: int, monkeypatch: pytest.MonkeyPatch) -> bytes:
    """An official-SMPL-like Python-2 pickle.

    shapedirs a chumpy Ch, v_template a chumpy transpose of one, posedirs a chumpy Reshape,
    J_regressor a scipy csc_matrix as old scipy pickled it (module scipy.sparse.csc, state
    with '_shape', 'format', ...).
    """

    class Ch:
        pass

    class Reshape:
        pass

    class transpose:  # noqa: N801 (chumpy's name)
        pass

    class csc_matrix:  # noqa: N801 (scipy's name)
        pass

    def chumpy(cls, **terms):
        obj = cls.__new__(cls)
        # chumpy's own bookkeeping travels in the state too
        obj.__dict__.update(
            terms, _dirty_vars=set(terms), _itr=None, _depends_on_deps={}, _make_dense=False, _make_sparse=False
        )
        return obj

    dense = data.J_regressor
    cols, rows = np.nonzero(dense.T)  # column-major order, as csc stores it
    sparse = csc_matrix.__new__(csc_matrix)
    sparse.__dict__.update(
        _shape=dense.shape,
        maxprint=50,
        format="csc",
        data=dense[rows, cols],
        indices=rows.astype(np.int32),
        indptr=np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=dense.shape[1]))]).astype(np.int32),
    )
    content = smpl_dict(data)
    with fake_modules(
        monkeypatch, {"chumpy.ch": [Ch], "chumpy.reordering": [Reshape, transpose], "scipy.sparse.csc": [csc_matrix]}
    ):
        content["shapedirs"] = chumpy(Ch, x=data.shapedirs)
        content["v_template"] = chumpy(transpose, a=chumpy(Ch, x=np.ascontiguousarray(data.v_template.T)), axes=None)
        content["posedirs"] = chumpy(Reshape, a=chumpy(Ch, x=data.posedirs.ravel()), newshape=data.posedirs.shape)
        content["J_regressor"] = sparse
        content["J_regressor_prior"] = sparse
        buffer = io.BytesIO()
        Python2StylePickler(buffer, protocol=protocol).dump(content)
    raw = buffer.getvalue()
    assert b"chumpy.ch" in raw and b"scipy.sparse.csc" in raw and b"numpy.core.multiarray" in raw
    assert b"_codecs" not in raw and b"numpy._core" not in raw
    return raw


# ---------------------------------------------------------------- reading official-style pickles
@pytest.mark.parametrize("protocol", [0, 2], ids=["protocol0-copy_reg", "protocol2-newobj"])
def test_reads_chumpy_pickle_without_chumpy_or_scipy(tmp_path, monkeypatch, protocol):
    data = random_body_data(seed=1)
    raw = chumpy_like_pickle(data, protocol, monkeypatch)
    path = tmp_path / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl"
    path.write_bytes(raw)
    with monkeypatch.context() as patch:
        for name in ("chumpy", "chumpy.ch", "scipy", "scipy.sparse"):
            patch.setitem(sys.modules, name, None)
        read = read_body_file(path)
    assert_same_body(read, data)
    assert read.name == path.name


def test_chumpy_cycle_is_an_input_error(tmp_path, monkeypatch):
    class Reshape:
        pass

    with fake_modules(monkeypatch, {"chumpy.reordering": [Reshape]}):
        loop = Reshape.__new__(Reshape)
        loop.__dict__.update(a=loop, newshape=(-1, 3))  # its own operand
        content = smpl_dict(random_body_data())
        content["v_template"] = loop
        raw = pickle.dumps(content, protocol=2)
    path = tmp_path / "loop.pkl"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=r"loop\.pkl: key 'v_template' is not a numeric array \(RecursionError"):
        read_body_file(path)


@pytest.mark.parametrize("layout", ["csc_matrix", "csr_matrix", "csr_array"])
@pytest.mark.parametrize("protocol", [2, 4])
def test_reads_real_scipy_sparse_regressor(tmp_path, monkeypatch, layout, protocol):
    sparse = pytest.importorskip("scipy.sparse")  # only to write the fixture; the reader never imports it
    data = random_body_data(seed=2)
    content = smpl_dict(data)
    content["J_regressor"] = getattr(sparse, layout)(data.J_regressor)
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(content, protocol=protocol))
    with monkeypatch.context() as patch:
        for name in ("scipy", "scipy.sparse"):
            patch.setitem(sys.modules, name, None)
        read = read_body_file(path)
    np.testing.assert_allclose(read.J_regressor, data.J_regressor, rtol=0, atol=0)


def test_root_parent_stored_as_minus_one(tmp_path):
    data = random_body_data(seed=3)
    content = smpl_dict(data)
    content["kintree_table"] = np.stack([data.parents, np.arange(24)]).astype(np.int64)
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps(content))
    np.testing.assert_array_equal(read_body_file(path).parents, skeleton.PARENTS)


# ---------------------------------------------------------------- refusing code
class _Call:
    """Pickles as a call of ``function(*args)``: what a malicious file does."""

    def __init__(self, function, *args):
        self.function, self.args = function, args

    def __reduce__(self):
        return self.function, self.args


def _evil_payloads(marker: str):
    return {
        "os.system": _Call(os.system, f"touch {marker}"),
        "builtins.eval": _Call(builtins.eval, f"open({marker!r}, 'w').close()"),
        "builtins.exec": _Call(builtins.exec, f"open({marker!r}, 'w').close()"),
        "builtins.open": _Call(builtins.open, marker, "w"),
        "numpy.save": _Call(np.save, marker, np.zeros(1)),
        "subprocess.Popen": _Call(subprocess.Popen, ["touch", marker]),
    }


@pytest.mark.parametrize("payload", list(_evil_payloads("x")))
@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_refuses_pickles_that_call_code(tmp_path, payload, protocol):
    marker = tmp_path / "pwned"
    content = smpl_dict(random_body_data(seed=4))
    content["posedirs"] = _evil_payloads(str(marker))[payload]  # amid valid arrays
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    path.write_bytes(pickle.dumps(content, protocol=protocol))
    with pytest.raises(InputError, match=r"refused to load the global") as err:
        read_body_file(path)
    assert str(path) in str(err.value)
    assert not marker.exists(), "the pickle's code ran"


class _CallThenSet(_Call):
    """Pickles as ``function(*args).__setstate__(state)``."""

    def __init__(self, function, args, state):
        super().__init__(function, *args)
        self.state = state

    def __reduce__(self):
        return self.function, self.args, self.state


def test_refuses_allowed_helpers_used_as_gadgets(tmp_path):
    # copyreg._reconstructor and _codecs.encode are allowed, but only for what pickles of
    # stand-ins and bytes need; numpy refuses raw bytes posing as object pointers.
    reconstruct = np.zeros(1).__reduce__()[0]
    gadgets = {
        "reconstructor": _Call(copyreg._reconstructor, np.ndarray, object, None),
        "codecs": _Call(codecs.encode, "x", "rot13"),
        "object-array-from-bytes": _CallThenSet(
            reconstruct, (np.ndarray, (0,), b"b"), (1, (1,), np.dtype("O"), False, b"\x01" * 8)
        ),
    }
    for gadget in gadgets.values():
        path = tmp_path / "g.pkl"
        path.write_bytes(pickle.dumps({"v_template": gadget}, protocol=2))
        with pytest.raises(InputError, match="refused|corrupt"):
            read_body_file(path)


def test_refuses_chumpy_expressions_with_a_hint(tmp_path, monkeypatch):
    class add:  # noqa: N801 (chumpy.ch_ops's name)
        pass

    with fake_modules(monkeypatch, {"chumpy.ch_ops": [add]}):
        raw = pickle.dumps({"v_template": add.__new__(add)}, protocol=2)
    path = tmp_path / "expr.pkl"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=r"chumpy\.ch_ops\.add.*chumpy expression"):
        read_body_file(path)


# ---------------------------------------------------------------- npz and folder layouts
def test_reads_npz(tmp_path):
    data = random_body_data(seed=5)
    path = tmp_path / "model.npz"
    np.savez(path, **smpl_dict(data))
    assert_same_body(read_body_file(path), data)


def test_folder_layouts_pick_the_gender(tmp_path):
    bodies = {g: random_body_data(seed=10 + i) for i, g in enumerate(("neutral", "male", "female"))}
    (tmp_path / "smpl").mkdir()
    write_body_pkl(bodies["neutral"], tmp_path / "SMPL_NEUTRAL.pkl")
    write_body_npz(bodies["male"], tmp_path / "SMPL_MALE.npz")
    write_body_pkl(bodies["female"], tmp_path / "smpl" / "SMPL_FEMALE.pkl")  # smplx's model_path/smpl layout
    for gender, data in bodies.items():
        read = read_body_file(tmp_path, gender=gender)
        assert_same_body(read, data)
        assert read.name == f"SMPL_{gender.upper()}.{'npz' if gender == 'male' else 'pkl'}"


def test_folder_with_smpls_own_download_names(tmp_path):
    data = random_body_data(seed=6)
    path = tmp_path / "basicModel_f_lbs_10_207_0_v1.0.0.pkl"
    path.write_bytes(pickle.dumps(smpl_dict(data), protocol=2))
    assert resolve_body_path(tmp_path, gender="female") == path
    assert_same_body(read_body_file(tmp_path, gender="female"), data)
    (tmp_path / "basicmodel_f_lbs_10_207_0_v1.1.0.pkl").write_bytes(path.read_bytes())
    with pytest.raises(InputError, match="several female SMPL files"):
        read_body_file(tmp_path, gender="female")


def test_folder_missing_gender_lists_what_is_there(tmp_path):
    write_body_pkl(random_body_data(), tmp_path / "SMPL_NEUTRAL.pkl")
    (tmp_path / "smpl").mkdir()
    write_body_npz(random_body_data(), tmp_path / "smpl" / "SMPL_FEMALE.npz")
    with pytest.raises(FileNotFoundError, match=r"no male SMPL model.*SMPL_NEUTRAL\.pkl, smpl/SMPL_FEMALE\.npz"):
        read_body_file(tmp_path, gender="male")


# ---------------------------------------------------------------- errors, each naming the file
def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere.pkl"):
        read_body_file(tmp_path / "nothere.pkl")


def test_unknown_gender_and_suffix(tmp_path):
    with pytest.raises(InputError, match="gender"):
        read_body_file(tmp_path, gender="other")
    (tmp_path / "model.txt").write_text("x")
    with pytest.raises(InputError, match=r"\.pkl or \.npz"):
        read_body_file(tmp_path / "model.txt")


@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_truncated_and_garbage_files(tmp_path, suffix):
    path = tmp_path / f"SMPL_NEUTRAL{suffix}"
    write_body_file(random_body_data(), path)
    whole = path.read_bytes()
    for broken in (whole[: len(whole) // 2], whole[:7], b"\x00garbage" * 10):
        path.write_bytes(broken)
        with pytest.raises(InputError, match=r"truncated or corrupt|refused") as err:
            read_body_file(path)
        assert str(path) in str(err.value)


def test_npz_with_pickled_objects_is_refused(tmp_path):
    path = tmp_path / "m.npz"
    content = smpl_dict(random_body_data())
    content["J_regressor"] = np.array([content["J_regressor"], None], dtype=object)
    np.savez(path, **content)
    with pytest.raises(InputError, match="pickled objects"):
        read_body_file(path)


def test_not_a_dict(tmp_path):
    path = tmp_path / "list.pkl"
    path.write_bytes(pickle.dumps([np.zeros(3)]))
    with pytest.raises(InputError, match="expected a pickled dict"):
        read_body_file(path)


def _write_modified(tmp_path, suffix: str = ".pkl", **changes) -> str:
    content = smpl_dict(random_body_data(seed=7))
    for key, value in changes.items():
        if value is None:
            del content[key]
        else:
            content[key] = value
    path = tmp_path / f"SMPL_NEUTRAL{suffix}"
    if suffix == ".pkl":
        path.write_bytes(pickle.dumps(content))
    else:
        np.savez(path, **content)
    return path


@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_missing_key(tmp_path, suffix):
    path = _write_modified(tmp_path, suffix, weights=None)
    with pytest.raises(InputError, match=r"SMPL_NEUTRAL.*missing SMPL keys \['weights'\]"):
        read_body_file(path)


def _bad_values():
    data = random_body_data(seed=7)
    nan_template = data.v_template.copy()
    nan_template[5, 1] = np.nan
    inf_weights = data.weights.copy()
    inf_weights[3, 2] = np.inf
    shuffled_tree = np.stack([skeleton.PARENTS, np.arange(24)[::-1]])
    return {
        "weights-shape": ({"weights": data.weights[:, :23]}, r"field 'weights' expected shape \(V, 24\)"),
        "posedirs-shape": ({"posedirs": data.posedirs[:, :, :200]}, r"field 'posedirs' expected shape \(V, 3, 207\)"),
        "regressor-vertices": ({"J_regressor": data.J_regressor[:, :-1]}, r"field 'J_regressor'"),
        "few-betas": ({"shapedirs": data.shapedirs[:, :, :5]}, "at least 10 shape directions"),
        "nan-template": ({"v_template": nan_template}, r"field 'v_template' holds non-finite"),
        "inf-weights": ({"weights": inf_weights}, r"field 'weights' holds non-finite"),
        "kintree-shape": ({"kintree_table": np.zeros((3, 24), np.int64)}, r"kintree_table.*expected shape \(2, 24\)"),
        "kintree-order": ({"kintree_table": shuffled_tree}, "row 1 must list the joints"),
        "faces-float": ({"f": data.faces + 0.5}, "key 'f' expected integers"),
        "faces-range": ({"f": data.faces + data.num_vertices}, "indexes vertices outside"),
        "text-array": ({"weights": np.array(["a", "b"])}, "key 'weights' is not a numeric array"),
    }


@pytest.mark.parametrize("case", list(_bad_values()))
def test_bad_shapes_and_values_name_the_file(tmp_path, case):
    changes, message = _bad_values()[case]
    path = _write_modified(tmp_path, **changes)
    with pytest.raises(InputError, match=message) as err:
        read_body_file(path)
    assert "SMPL_NEUTRAL.pkl" in str(err.value)


def test_inconsistent_sparse_storage(tmp_path):
    sparse = pytest.importorskip("scipy.sparse")
    data = random_body_data(seed=8)
    regressor = sparse.csc_matrix(data.J_regressor)
    regressor.indices[0] = data.num_vertices + 3  # a row outside the matrix
    content = smpl_dict(data)
    content["J_regressor"] = regressor
    path = tmp_path / "m.pkl"
    path.write_bytes(pickle.dumps(content, protocol=2))
    with pytest.raises(InputError, match=r"m\.pkl: key 'J_regressor': scipy.sparse csc matrix: inconsistent"):
        read_body_file(path)


# ---------------------------------------------------------------- writing
@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_round_trip(tmp_path, suffix):
    data = random_body_data(seed=9)
    path = write_body_file(data, tmp_path / "sub" / f"out{suffix}")
    read = read_body_file(path)
    assert_same_body(read, data)
    assert read.name == f"out{suffix}"
    assert str(read_body_arrays(path)["bs_style"]) == "lbs"  # the extra keys travel too
    assert os.listdir(path.parent) == [path.name], "a temporary file was left behind"


def test_written_pkl_is_plain_numpy_smpl_format(tmp_path):
    data = random_body_data(seed=9)
    path = write_body_pkl(data, tmp_path / "out.pkl")
    with open(path, "rb") as f:
        content = pickle.load(f, encoding="latin1")  # ours: a plain load is safe here
    assert all(isinstance(v, (np.ndarray, str)) for v in content.values())
    assert content["kintree_table"][0, 0] == ROOT_PARENT_UINT32
    np.testing.assert_array_equal(content["kintree_table"][0, 1:], skeleton.PARENTS[1:])
    np.testing.assert_allclose(content["J"], data.J_regressor @ data.v_template)
    raw = path.read_bytes()
    assert b"chumpy" not in raw and b"scipy" not in raw
    assert b"numpy.core.multiarray\n_reconstruct" in raw and b"numpy._core" not in raw  # NumPy 1 reads it too


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    old, new = random_body_data(seed=1), random_body_data(seed=2)
    path = write_body_pkl(old, tmp_path / "m.pkl")

    def disk_full(fd):
        raise OSError("disk full")

    monkeypatch.setattr("coin_warp.body.files.os.fsync", disk_full)  # fails after the bytes are written
    with pytest.raises(OSError, match="disk full"):
        write_body_pkl(new, path)
    assert_same_body(read_body_file(path), old)
    assert os.listdir(tmp_path) == ["m.pkl"]


def test_writer_checks_the_suffix(tmp_path):
    with pytest.raises(InputError, match=r"'\.pkl' file name"):
        write_body_pkl(random_body_data(), tmp_path / "m.npz")
    with pytest.raises(InputError, match=r"\.pkl or \.npz"):
        write_body_file(random_body_data(), tmp_path / "m.obj")


# ---------------------------------------------------------------- smplx loads what we write
def _body_for(kind: str) -> BodyModelData:
    if kind == "builtin":
        if not HAVE_BUILTIN:
            pytest.skip(NO_BUILTIN)
        from coin_warp.body import load_body_data

        return load_body_data()
    # full SMPL size: smplx picks extra keypoints at fixed vertex ids up to 6624
    return random_body_data(seed=21, num_vertices=6890, num_faces=13776, name="random-smpl-size")


@pytest.fixture(scope="module", params=["random", "builtin"])
def written_smpl(request, tmp_path_factory):
    data = _body_for(request.param)
    return data, write_body_pkl(data, tmp_path_factory.mktemp(request.param) / "SMPL_NEUTRAL.pkl")


def _random_inputs(n: int, dtype, device, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    make = lambda *shape, scale: (torch.randn(*shape, generator=g, dtype=torch.float64) * scale).to(device, dtype)  # noqa: E731
    return dict(
        betas=make(n, 10, scale=1.0),
        global_orient=make(n, 3, scale=1.0),
        body_pose=make(n, 69, scale=0.5),
        transl=make(n, 3, scale=0.5),
    )


def _smplx_model(path, dtype, device):
    smplx = pytest.importorskip("smplx")
    return smplx.SMPL(model_path=str(path), num_betas=10, dtype=dtype).to(device)


@pytest.mark.parametrize("backend", ["warp", "torch"])
def test_smplx_loads_written_pkl_and_agrees_float32(written_smpl, device, backend):
    data, path = written_smpl
    theirs = _smplx_model(path, torch.float32, device)
    ours = BodyModel(data, dtype=torch.float32, device=device)
    inputs = _random_inputs(3, torch.float32, device)
    with torch.no_grad():
        out_theirs = theirs(**inputs)
        out_ours = ours(**inputs, backend=backend)
    assert out_theirs.vertices.shape == out_ours.vertices.shape
    assert (out_theirs.vertices - out_ours.vertices).abs().max().item() <= 1e-5
    assert (out_theirs.joints[:, :24] - out_ours.joints).abs().max().item() <= 1e-5


@pytest.mark.parametrize("backend", ["warp", "torch"])
def test_smplx_gradients_agree_float64(written_smpl, device, backend):
    data, path = written_smpl
    theirs = _smplx_model(path, torch.float64, device)
    # smplx passes every array through float32 (utils.to_np) even for dtype=float64
    via_float32 = {
        f: getattr(data, f).astype(np.float32).astype(np.float64)
        for f in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights")
    }
    ours = BodyModel(dataclasses.replace(data, **via_float32), dtype=torch.float64, device=device)
    inputs = _random_inputs(2, torch.float64, device, seed=1)
    g = torch.Generator().manual_seed(2)
    vertex_weights = torch.randn(2, data.num_vertices, 3, generator=g, dtype=torch.float64).to(device)
    joint_weights = torch.randn(2, 24, 3, generator=g, dtype=torch.float64).to(device)

    # smplx's Rodrigues adds 1e-8 to every axis-angle component (angle = |r + 1e-8|), which
    # moves its gradients by ~1e-8; so smplx gets rotation matrices (pose2rot=False) made by
    # our conversion, and all that follows is compared to float64 round-off.  (The float32
    # test above runs smplx's own Rodrigues.)
    def smplx_on_matrices(x):
        mats = axis_angle_to_matrix(torch.cat([x["global_orient"], x["body_pose"]], 1).reshape(-1, 24, 3))
        return theirs(
            betas=x["betas"], global_orient=mats[:, :1], body_pose=mats[:, 1:], transl=x["transl"], pose2rot=False
        )

    grads = []
    for run in (smplx_on_matrices, lambda x: ours(**x, backend=backend)):
        leaves = {k: v.clone().requires_grad_(True) for k, v in inputs.items()}
        out = run(leaves)
        loss = (out.vertices * vertex_weights).sum() + (out.joints[:, :24] * joint_weights).sum()
        grads.append(torch.autograd.grad(loss, list(leaves.values())))
    for name, g_theirs, g_ours in zip(inputs, *grads, strict=True):
        torch.testing.assert_close(g_ours, g_theirs, rtol=1e-9, atol=1e-9, msg=lambda m, name=name: f"{name}: {m}")


@pytest.mark.skipif(not HAVE_BUILTIN, reason=NO_BUILTIN)
@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_builtin_round_trip(tmp_path, suffix):
    from coin_warp.body import load_body_data

    data = load_body_data()
    assert_same_body(read_body_file(write_body_file(data, tmp_path / f"SMPL_NEUTRAL{suffix}")), data)


# ---------------------------------------------------------------- the CLI
def _run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="coin-warp")
    body_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(list(argv))
    return args.run(args)


def _user_file(tmp_path, monkeypatch):
    """A user's official-style SMPL file (chumpy + sparse) in a smplx-style folder."""
    data = random_body_data(seed=31, name="user")
    (tmp_path / "models" / "smpl").mkdir(parents=True)
    path = tmp_path / "models" / "smpl" / "SMPL_MALE.pkl"
    path.write_bytes(chumpy_like_pickle(data, 2, monkeypatch))
    return data, tmp_path / "models"


@pytest.mark.parametrize("suffix", [".pkl", ".npz"])
def test_cli_export_converts_a_users_file(tmp_path, monkeypatch, capsys, suffix):
    data, folder = _user_file(tmp_path, monkeypatch)
    out = tmp_path / f"converted{suffix}"
    assert _run_cli("body", "export", str(out), "--model", str(folder), "--gender", "male") == 0
    assert_same_body(read_body_file(out), data)
    assert "SMPL_MALE.pkl" in capsys.readouterr().out
    with pytest.raises(InputError, match="--force"):
        _run_cli("body", "export", str(out), "--model", str(folder), "--gender", "male")
    assert _run_cli("body", "export", str(out), "--model", str(folder / "smpl" / "SMPL_MALE.pkl"), "--force") == 0


@pytest.mark.skipif(not HAVE_BUILTIN, reason=NO_BUILTIN)
def test_cli_export_builtin_by_default(tmp_path):
    from coin_warp.body import load_body_data

    assert _run_cli("body", "export", str(tmp_path / "builtin.pkl")) == 0
    assert_same_body(read_body_file(tmp_path / "builtin.pkl"), load_body_data())


def test_cli_info(tmp_path, monkeypatch, capsys):
    data, folder = _user_file(tmp_path, monkeypatch)
    assert _run_cli("body", "info", "--model", str(folder), "--gender", "male") == 0
    out = capsys.readouterr().out
    height = data.v_template[:, 1].max() - data.v_template[:, 1].min()
    for expected in (
        f"vertices:          {data.num_vertices}",
        f"faces:             {data.faces.shape[0]}",
        "joints:            24",
        f"height:            {height:.3f} m",
        str((folder / "smpl" / "SMPL_MALE.pkl").resolve()),
    ):
        assert expected in out


def test_cli_show_calls_the_renderer(tmp_path, monkeypatch):
    # The renderer is another module's (coin_warp.body.render); here only the wiring is checked.
    data, folder = _user_file(tmp_path, monkeypatch)
    calls = []
    render = types.ModuleType("coin_warp.body.render")
    render.render_body_sheet = lambda model, out_path, **kw: calls.append((model, out_path, kw))
    monkeypatch.setitem(sys.modules, "coin_warp.body.render", render)
    out = tmp_path / "sheet.png"
    assert (
        _run_cli(
            "body", "show", "--out", str(out), "--model", str(folder), "--gender", "male", "--poses", "3", "--seed", "7"
        )
        == 0
    )
    ((model, out_path, kw),) = calls
    assert isinstance(model, BodyModel) and model.v_template.shape == (data.num_vertices, 3)
    assert str(out_path) == str(out) and kw == {"num_random_poses": 3, "seed": 7}
    with pytest.raises(InputError, match="--poses"):
        _run_cli("body", "show", "--out", str(out), "--poses", "-1")


def test_cli_errors_are_reported_not_raised(tmp_path, monkeypatch, capsys):
    from coin_warp import cli

    monkeypatch.setattr(cli, "COMMAND_MODULES", ("coin_warp.body.cli",))
    assert cli.main(["body", "info", "--model", str(tmp_path / "missing.pkl")]) == 3  # a missing file (docs/errors.md)
    assert "missing.pkl: no such SMPL model file or folder" in capsys.readouterr().err
