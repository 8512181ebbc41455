"""Every tutorial notebook runs from top to bottom in smoke-test mode.

Each ``notebooks/*.ipynb`` (as found at collection time) is one test: it is executed
with nbclient in a fresh kernel of *this* interpreter (``sys.executable``, through a
temporary kernel spec, so that the kernel sees the packages the tests see), with
``TORCHPILCO_SMOKE_TEST=1`` (the notebooks shrink their experiments, as BoTorch's
tutorials do with ``SMOKE_TEST``) and ``MPLBACKEND=Agg``, in a temporary working
directory. Nothing is written back into the notebooks.

pytest's warnings-as-errors does not reach the kernel: a warning inside a notebook is
printed in its output, not raised.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
CELL_TIMEOUT_S = 300  # per cell; smoke-mode notebooks should take seconds
KERNEL_NAME = "torchpilco-test-python"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
KERNEL_ENV = {
    "TORCHPILCO_SMOKE_TEST": "1",
    "MPLBACKEND": "Agg",
    "PYDEVD_DISABLE_FILE_VALIDATION": "1",
}


def _kernel_manager(spec_dir: Path):
    """A kernel manager for a kernel spec that runs ``sys.executable -m ipykernel_launcher``.

    A spec of our own, not the installed ``python3`` one: that one may start another
    interpreter (its ``argv`` is often a bare ``python``), and installing a spec
    (``ipykernel install``) would change the user's Jupyter set-up.
    """
    pytest.importorskip("ipykernel")
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager

    kernel_dir = spec_dir / "kernels" / KERNEL_NAME
    kernel_dir.mkdir(parents=True)
    spec = {
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "torchpilco tests",
        "language": "python",
        "env": KERNEL_ENV,
    }
    (kernel_dir / "kernel.json").write_text(json.dumps(spec), encoding="utf-8")
    ksm = KernelSpecManager(kernel_dirs=[str(spec_dir / "kernels")], ensure_native_kernel=False)
    return KernelManager(kernel_name=KERNEL_NAME, kernel_spec_manager=ksm)


def execute_notebook(path: Path, workdir: Path, timeout: int = CELL_TIMEOUT_S):
    """Run the notebook at ``path`` in smoke-test mode in ``workdir``; return it executed.

    Raises:
        nbclient.exceptions.CellExecutionError: a cell raised; the message holds the
            cell's source and traceback.
    """
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(path, as_version=4)
    km = _kernel_manager(workdir / ".kernelspec")
    client = nbclient.NotebookClient(
        nb,
        km=km,
        kernel_name=KERNEL_NAME,
        timeout=timeout,
        allow_errors=False,
        resources={"metadata": {"path": str(workdir)}},  # the kernel's working directory
    )
    client.execute(cleanup_kc=True)  # our km: shut the kernel down and close its sockets
    return nb


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path: Path, tmp_path: Path):
    """The notebook runs without an error in smoke-test mode."""
    nbclient = pytest.importorskip("nbclient")
    failure = None
    try:
        execute_notebook(path, tmp_path)
    except nbclient.exceptions.CellExecutionError as err:
        failure = f"{path.name}: {_ANSI.sub('', str(err))}"
    if failure is not None:  # the failing cell and its traceback, without terminal colours
        pytest.fail(failure, pytrace=False)


def test_harness_kernel_environment(tmp_path: Path):
    """The harness's kernel is this interpreter, in smoke mode, Agg, in a scratch directory."""
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_code_cell(
            "import os, sys\n"
            "import matplotlib\n"
            "import torchpilco, walkers\n"
            "print(sys.executable)\n"
            "print(os.environ['TORCHPILCO_SMOKE_TEST'])\n"
            "print(matplotlib.get_backend().lower())\n"
            "print(os.getcwd())\n"
        )
    ]
    path = tmp_path / "harness.ipynb"
    nbformat.write(nb, path)
    workdir = tmp_path / "work"
    workdir.mkdir()
    out = execute_notebook(path, workdir, timeout=120)
    text = "".join(o.get("text", "") for o in out.cells[0].outputs).split()
    assert Path(text[0]).resolve() == Path(sys.executable).resolve()
    assert text[1:3] == ["1", "agg"]
    assert Path(text[3]).resolve() == workdir.resolve()
