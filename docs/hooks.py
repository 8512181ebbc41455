"""MkDocs hooks of the torchpilco site (loaded by ``hooks:`` in ``mkdocs.yml``).

1. Tutorials: every ``notebooks/*.ipynb`` beside ``mkdocs.yml`` becomes a page
   ``notebooks/<name>.ipynb`` of the site. The notebooks stay where they are (no
   copy, no symlink); mkdocs-jupyter renders them without executing them.
2. Optional navigation: a nav entry whose value is a string, or a list of strings,
   starting with ``glob:`` is replaced by the site files that match the pattern
   (in the given order, each file once, each pattern's matches sorted by name);
   a section that matches nothing is dropped. A new tutorial or walker page thus
   shows up without an edit of ``mkdocs.yml``, and a page that does not exist yet
   breaks nothing, not even with ``--strict``.
3. API pages: reST roles left in docstrings (``:class:`Gaussian```,
   ``:meth:`~torchpilco.propagation.base.Propagator.step```) become links to the
   documented object when the name is unambiguous, plain code otherwise.
"""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path
from typing import Any

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

NOTEBOOK_DIR = "notebooks"  # relative to the folder of mkdocs.yml
GLOB = "glob:"

_ROLE = re.compile(
    r":(?:py:)?(?:class|meth|func|attr|mod|data|exc|obj|const):<code>(~?)([\w.]+)</code>"
)
_ROLE_ID = "torchpilco-docs-role:"
_MARKED = re.compile(
    r'<autoref identifier="' + _ROLE_ID + r'([\w.]+)" optional>(<code>[^<]*</code>)</autoref>'
)
_OBJECT_ID = re.compile(r'id="((?:torchpilco|walkers)(?:\.\w+)*)"')


def _project_root(config: Any) -> Path:
    return Path(config.config_file_path).resolve().parent


@event_priority(50)  # before mkdocs-jupyter's on_files wraps the notebooks as pages
def on_files(files: Files, config: Any) -> Files:
    """Add the notebooks as tutorial pages, then expand the ``glob:`` nav entries."""
    # 1. the notebooks, as files of the project root: `notebooks/<name>.ipynb` in the
    #    site too (not File.generated: mkdocs-jupyter's wrapper needs a real src_dir)
    root = _project_root(config)
    nb_dir = root / NOTEBOOK_DIR
    for path in sorted(nb_dir.glob("*.ipynb")) if nb_dir.is_dir() else []:
        uri = f"{NOTEBOOK_DIR}/{path.name}"
        if files.get_file_from_path(uri) is None:
            files.append(File(uri, str(root), config.site_dir, config.use_directory_urls))
    # 2. the nav (read from the config after this event, by get_navigation)
    if config.nav is not None:
        uris = sorted(f.src_uri for f in files if f.is_documentation_page() or _is_nb(f))
        config.nav = _expand(config.nav, uris)
    return files


def _is_nb(f: File) -> bool:
    return f.src_uri.endswith(".ipynb")


def _expand(nav: Any, uris: list[str]) -> Any:
    """Replace ``glob:`` strings in a nav tree by the matching documentation files."""
    if isinstance(nav, list):
        out = []
        for item in nav:
            new = _expand(item, uris)
            if new is None:
                continue
            if _is_glob_result(item, new):
                out.extend(new)
            else:
                out.append(new)
        return out
    if isinstance(nav, dict):
        out_dict = {}
        for title, value in nav.items():
            if _has_glob(value):
                matches = _match(value if isinstance(value, list) else [value], uris)
                if not matches:
                    continue  # an optional section with no page yet
                out_dict[title] = matches
            else:
                out_dict[title] = _expand(value, uris)
        return out_dict or None
    if isinstance(nav, str) and nav.startswith(GLOB):
        return _match([nav], uris)
    return nav


def _is_glob_result(item: Any, new: Any) -> bool:
    # a bare ``- glob:...`` list item expands in place to several pages
    return isinstance(item, str) and item.startswith(GLOB) and isinstance(new, list)


def _has_glob(value: Any) -> bool:
    if isinstance(value, str):
        return value.startswith(GLOB)
    return (
        isinstance(value, list)
        and bool(value)
        and all(isinstance(v, str) for v in value)
        and any(v.startswith(GLOB) for v in value)
    )


def _match(patterns: list[str], uris: list[str]) -> list[str]:
    """The files matching each pattern in turn, each once; plain strings pass through."""
    out: list[str] = []
    for pattern in patterns:
        if not pattern.startswith(GLOB):
            hits = [pattern]
        else:
            hits = [u for u in uris if fnmatch.fnmatchcase(u, pattern[len(GLOB) :])]
        out.extend(h for h in hits if h not in out)
    return out


def on_page_content(html: str, page: Any, config: Any, files: Files) -> str:
    """Mark reST roles of docstrings (``:class:`~a.B```) for :func:`on_env` to link."""
    if not page.file.src_uri.startswith("api/"):
        return html

    def mark(m: re.Match[str]) -> str:
        name = m.group(2)
        shown = name.rsplit(".", 1)[-1] if m.group(1) else name
        return f'<autoref identifier="{_ROLE_ID}{name}" optional><code>{shown}</code></autoref>'

    return _ROLE.sub(mark, html)


@event_priority(0)  # after every page is rendered, before autorefs (-50) resolves links
def on_env(env: Any, config: Any, files: Files) -> Any:
    """Point the marked roles at the documented objects; unknown names stay plain code."""
    pages = [f.page for f in files if f.page is not None and f.page.content]
    ids = {i for p in pages for i in _OBJECT_ID.findall(p.content or "")}

    def link(m: re.Match[str]) -> str:
        target = _resolve(m.group(1), ids)
        if target is None:
            return m.group(2)
        return f'<autoref identifier="{target}" optional>{m.group(2)}</autoref>'

    for p in pages:
        content = p.content or ""
        if _ROLE_ID in content:
            p.content = _MARKED.sub(link, content)
    return env


def _resolve(name: str, ids: set[str]) -> str | None:
    """The one documented object that ``name`` (possibly shortened or re-exported) means."""
    parts = name.split(".")
    for k in range(len(parts)):
        suffix = ".".join(parts[k:])
        hits = [i for i in ids if i == suffix or i.endswith("." + suffix)]
        if len(hits) == 1:
            return hits[0]
        if hits:
            return None  # ambiguous (e.g. a bare method name): leave it unlinked
    return None


def on_serve(server: Any, config: Any, builder: Any) -> Any:
    """``mkdocs serve`` also rebuilds when a notebook changes."""
    nb_dir = _project_root(config) / NOTEBOOK_DIR
    if nb_dir.is_dir():
        server.watch(str(nb_dir))
    return server
