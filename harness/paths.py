"""Where the repository and the test artifacts are."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository (the directory holding pyproject.toml)
ARTIFACTS = ROOT / "tests" / "artifacts"  # logs and JSON results kept after a run (git-ignored)

_UNSAFE = re.compile(r"[^\w.+-]+")


def artifact_dir(*parts: str) -> Path:
    """``tests/artifacts/<parts...>``, each part made file-name safe (created).

    Parameters
    ----------
    *parts : str
        Path components, e.g. a test module and a test name (``test_x[a/b]`` becomes ``test_x_a_b_``).

    Returns
    -------
    Path
        The directory, which exists on return.
    """
    path = ARTIFACTS.joinpath(*(_UNSAFE.sub("_", p) for p in parts))
    path.mkdir(parents=True, exist_ok=True)
    return path


def artifact_dir_of(request) -> Path:
    """``tests/artifacts/<test module>/<test name>/`` of a pytest ``request`` (created)."""
    return artifact_dir(request.module.__name__.rsplit(".", 1)[-1], request.node.name)
