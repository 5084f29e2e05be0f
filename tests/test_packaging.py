"""How ``coin_warp.kernels`` is found: the top-level kernels/ folder in a checkout, nothing else."""

from __future__ import annotations

import os
import subprocess
import sys

from coin_warp._source_kernels import PACKAGE, SourceKernelsFinder, source_kernels_folder

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_source_checkout_maps_only_the_kernels_package():
    # a fresh interpreter from the repository root, as `python -m pytest` runs the tests
    code = (
        "import importlib.util, coin_warp, coin_warp.kernels.body as body\n"
        "print(body.__file__)\n"
        "print(importlib.util.find_spec('coin_warp.setup'))\n"
        "print(importlib.util.find_spec('coin_warp.scripts'))\n"
    )
    env = dict(os.environ, PYTHONPATH=ROOT)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    body_file, setup_spec, scripts_spec = out.stdout.split()
    assert os.path.samefile(body_file, os.path.join(ROOT, "kernels", "body.py"))
    assert setup_spec == "None"  # the repository root's setup.py is not a coin_warp module
    assert scripts_spec == "None"


def test_finder_answers_for_one_name_only(tmp_path):
    (tmp_path / "kernels").mkdir()
    (tmp_path / "kernels" / "__init__.py").write_text("")
    finder = SourceKernelsFinder(str(tmp_path / "kernels"))
    spec = finder.find_spec(PACKAGE)
    assert spec.origin == str(tmp_path / "kernels" / "__init__.py")
    assert spec.submodule_search_locations == [str(tmp_path / "kernels")]
    for other in ("coin_warp.setup", "coin_warp.kernels.body", "kernels", "coin_warp"):
        assert finder.find_spec(other) is None


def test_installed_layout_needs_no_finder(tmp_path):
    package = tmp_path / "coin_warp"
    (package / "kernels").mkdir(parents=True)  # a wheel's layout: kernels inside the package
    (tmp_path / "kernels").mkdir()
    (tmp_path / "kernels" / "__init__.py").write_text("")
    assert source_kernels_folder(str(package)) is None
    (package / "kernels").rmdir()  # a checkout's layout
    assert source_kernels_folder(str(package)) == str(tmp_path / "kernels")
    (tmp_path / "kernels" / "__init__.py").unlink()  # a package folder with no kernels anywhere
    assert source_kernels_folder(str(package)) is None
