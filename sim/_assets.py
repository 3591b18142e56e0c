"""Where the MJCF assets (``scene.xml`` and what it includes, textures, ``overview.png``) are.

The repository keeps ``assets/`` as its top-level folder; ``pyproject.toml`` maps it into the
distribution as the data-only package ``sim/assets`` (no ``__init__.py``). So:

- a wheel or ``pip install .``: the files are package data, ``site-packages/sim/assets/``,
  found with :func:`importlib.resources.files` from any working directory;
- a source tree (an editable install, or a script that puts the repository root on
  ``sys.path``): ``sim/`` has no ``assets/`` inside it, the files are the repository's
  ``assets/`` beside it.

Both are looked up relative to the ``sim`` package actually imported, never through another
install's import mapping: a checkout that imports its own ``sim`` gets its own ``assets/`` even
when the interpreter also holds an editable install of a different checkout.
"""
from __future__ import annotations

import contextlib
import importlib.resources
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # importlib.resources.abc is 3.11+; only the annotations need it
    from importlib.resources.abc import Traversable

_PACKAGE = "sim"
_FOLDER = "assets"
_MARKER = "scene.xml"  # what every scene loads; the folder holding it holds what it includes


def _installed() -> Traversable:
    """``sim/assets`` inside the imported distribution (a Path, or a zip entry if zipped)."""
    return importlib.resources.files(_PACKAGE) / _FOLDER


def _source_tree() -> Path:
    """The repository's top-level ``assets/`` when ``sim`` is imported from a source tree."""
    return Path(__file__).resolve().parent.parent / _FOLDER


def _not_found(installed: Traversable) -> FileNotFoundError:
    return FileNotFoundError(
        f"MuJoCo assets not found: neither the installed package data ({installed}) nor a "
        f"source tree's assets/ ({_source_tree()}) holds {_MARKER}. Reinstall the project "
        "(pip install .) or run it from a checkout that has its assets/ folder.")


def assets_dir() -> Path:
    """The folder on disk that holds ``scene.xml`` and the files it includes.

    Returns:
        a real directory (``MjSpec.from_file`` resolves ``<include>`` and texture files
        relative to it): the installed package data, else the source tree's ``assets/``.

    Raises:
        FileNotFoundError: no assets at all, or only inside a zipped install (there they are
            no files on disk; use :func:`assets_path`, which extracts them).
    """
    installed = _installed()
    if installed.joinpath(_MARKER).is_file():
        if isinstance(installed, Path):
            return installed
        raise FileNotFoundError(
            f"the MuJoCo assets are inside a zipped install ({installed}), not files on disk: "
            "use `with sim._assets.assets_path() as folder:` to get an extracted copy.")
    source = _source_tree()
    if (source / _MARKER).is_file():
        return source
    raise _not_found(installed)


@contextlib.contextmanager
def assets_path() -> Iterator[Path]:
    """Context manager: :func:`assets_dir`, or for a zipped install a temporary extracted copy.

    The copy (like :func:`importlib.resources.as_file`, which extracts single files only
    before Python 3.12) lives until the ``with`` block ends. Raises FileNotFoundError as
    :func:`assets_dir` does when there are no assets.
    """
    installed = _installed()
    if isinstance(installed, Path) or not installed.joinpath(_MARKER).is_file():
        yield assets_dir()
        return
    with tempfile.TemporaryDirectory(prefix="sim-assets-") as tmp:
        folder = Path(tmp) / _FOLDER
        _copy_tree(installed, folder)
        yield folder


def _copy_tree(src: Traversable, dst: Path) -> None:
    dst.mkdir()
    for item in src.iterdir():
        if item.is_dir():
            _copy_tree(item, dst / item.name)
        else:
            (dst / item.name).write_bytes(item.read_bytes())
