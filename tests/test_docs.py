"""The documentation site builds with warnings as errors, and its example runs.

The site is ``mkdocs.yml`` + ``docs/`` (mkdocs-material, mkdocstrings, mkdocs-jupyter);
``docs/hooks.py`` adds ``notebooks/*.ipynb`` as tutorial pages and fills the ``glob:``
entries of the navigation. The build tests skip when mkdocs is not installed
(``pip install -e ".[docs]"``).
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BUILD_TIMEOUT_S = 120


def _build(project: Path, site: Path) -> subprocess.CompletedProcess[str]:
    """``python -m mkdocs build --strict`` of ``project/mkdocs.yml`` into ``site``."""
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", PYTHONWARNINGS="ignore")
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet"]
        + ["--config-file", str(project / "mkdocs.yml"), "--site-dir", str(site)],
        cwd=project,
        env=env,
        capture_output=True,
        text=True,
        timeout=BUILD_TIMEOUT_S,
    )


def _assert_built(result: subprocess.CompletedProcess[str]) -> None:
    log = result.stdout + result.stderr
    assert result.returncode == 0, f"mkdocs build --strict failed:\n{log}"
    warnings = [line for line in log.splitlines() if line.startswith(("WARNING", "ERROR"))]
    assert not warnings, "mkdocs reported:\n" + "\n".join(warnings)


def _url(uri: str) -> str:
    """The site-relative URL of the page built from ``uri`` (directory URLs)."""
    stem = uri.rsplit(".", 1)[0]
    if stem == "index" or stem.endswith("/index"):
        return stem[: -len("index")]
    return stem + "/"


def _page(site: Path, uri: str) -> Path:
    """The HTML file of the page built from ``uri``."""
    return site / _url(uri) / "index.html"


@pytest.fixture(scope="module")
def mkdocs_available() -> None:
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    pytest.importorskip("mkdocs_jupyter")


def test_site_builds_strict(mkdocs_available, tmp_path):
    """The real site: every page, API module and notebook renders without a warning."""
    site = tmp_path / "site"
    _assert_built(_build(ROOT, site))
    home = _page(site, "index.md").read_text(encoding="utf-8")
    for uri in ("shapes.md", "api/index.md", "api/distributions.md"):
        assert _page(site, uri).is_file(), uri
    # every notebook is a tutorial page, listed in the navigation
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        assert _page(site, f"notebooks/{nb.name}").is_file(), nb.name
        assert _url(f"notebooks/{nb.name}") in home, f"{nb.name} is not in the navigation"
    # every page of docs/walkers and docs/api is in the navigation
    for md in sorted((ROOT / "docs").glob("*/*.md")):
        uri = md.relative_to(ROOT / "docs").as_posix()
        assert f'href="{_url(uri)}"' in home, f"{uri} is not in the navigation"


def test_tutorial_and_optional_pages(mkdocs_available, tmp_path):
    """A copy of the site with a new notebook and walker page: both appear by themselves."""
    nbformat = pytest.importorskip("nbformat")
    project = tmp_path / "project"
    project.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", project / "mkdocs.yml")
    shutil.copytree(ROOT / "docs", project / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for api_page in (project / "docs" / "api").glob("*.md"):  # the real build covers these
        api_page.write_text(f"# {api_page.stem}\n", encoding="utf-8")
    (project / "notebooks").mkdir()
    nb = nbformat.v4.new_notebook()
    nb.cells = [
        nbformat.v4.new_markdown_cell("# A smoke tutorial\n\nSome *text*."),
        nbformat.v4.new_code_cell("x = 1 + 1\nx", outputs=[]),
    ]
    nbformat.write(nb, project / "notebooks" / "99_smoke_tutorial.ipynb")
    walker_page = project / "docs" / "walkers" / "zz_test_walker.md"
    walker_page.parent.mkdir(exist_ok=True)
    walker_page.write_text("# Test walker\n\nA page.\n", encoding="utf-8")

    site = tmp_path / "site"
    _assert_built(_build(project, site))
    page = _page(site, "notebooks/99_smoke_tutorial.ipynb").read_text(encoding="utf-8")
    assert "<title>A smoke tutorial" in page  # the title comes from the notebook's H1
    home = _page(site, "index.md").read_text(encoding="utf-8")
    assert "notebooks/99_smoke_tutorial/" in home
    assert "walkers/zz_test_walker/" in home
    # the notebook itself is offered for download beside its page
    assert (site / "notebooks" / "99_smoke_tutorial" / "99_smoke_tutorial.ipynb").is_file()


def _load_hooks():
    pytest.importorskip("mkdocs")
    spec = importlib.util.spec_from_file_location("torchpilco_docs_hooks", ROOT / "docs/hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_nav_globs():
    """``glob:`` entries expand in order, each file once; empty sections disappear."""
    hooks = _load_hooks()
    uris = ["index.md", "notebooks/02_b.ipynb", "notebooks/01_a.ipynb", "walkers/biped.md"]
    nav = [
        {"Home": "index.md"},
        {"Tutorials": "glob:notebooks/*.ipynb"},
        {"Walkers": ["glob:walkers/compass_gait.md", "glob:walkers/biped.md", "glob:walkers/*"]},
        {"Empty": "glob:nothing/*.md"},
        {"API": ["api/index.md", "glob:api/costs.md"]},
    ]
    assert hooks._expand(nav, sorted(uris)) == [
        {"Home": "index.md"},
        {"Tutorials": ["notebooks/01_a.ipynb", "notebooks/02_b.ipynb"]},
        {"Walkers": ["walkers/biped.md"]},
        {"API": ["api/index.md"]},
    ]


def test_role_resolution():
    """reST roles link to the one documented object they name, else stay plain."""
    hooks = _load_hooks()
    ids = {"torchpilco.a.Gaussian", "torchpilco.b.P.predict", "torchpilco.c.Q.predict"}
    assert hooks._resolve("Gaussian", ids) == "torchpilco.a.Gaussian"
    assert hooks._resolve("torchpilco.Gaussian", ids) == "torchpilco.a.Gaussian"
    assert hooks._resolve("predict", ids) is None  # ambiguous
    assert hooks._resolve("P.predict", ids) == "torchpilco.b.P.predict"
    assert hooks._resolve("Missing", ids) is None


def _tested_blocks(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8")
    return re.findall(r"<!-- tested -->\n```python\n(.*?)```", text, flags=re.DOTALL)


def test_index_example_runs(capsys):
    """The first example of docs/index.md runs as printed."""
    blocks = _tested_blocks(ROOT / "docs" / "index.md")
    assert blocks, "docs/index.md has no <!-- tested --> python block"
    for code in blocks:
        exec(compile(code, "docs/index.md", "exec"), {"__name__": "docs_example"})
    out = capsys.readouterr().out
    assert "MomentMatching" in out and "ParticleSampling" in out
