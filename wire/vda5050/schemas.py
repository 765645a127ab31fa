"""The official VDA 5050 JSON Schemas (vendored under ``schemas/<version>/``, see its README) and
:func:`validate`.

The files are kept byte for byte as published; the known bugs of a release are mended here, in
:data:`_MENDS`, when a file is loaded, and each mend says which bug it answers.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from jsonschema import Draft202012Validator

__all__ = ["KINDS", "SUPPORTED_VERSIONS", "SchemaIssue", "schema", "validate"]

SCHEMA_DIR = Path(__file__).parent / "schemas"
#: protocol versions whose schemas are vendored
SUPPORTED_VERSIONS = ("2.0.0", "2.1.0")
#: message kinds, named as their topics and schema files
KINDS = ("order", "instantActions", "state", "visualization", "connection", "factsheet")
#: [-] schema errors reported per message (a hostile message may have thousands)
MAX_ISSUES = 10


def _strip_trailing_commas(text: str) -> str:
    return re.sub(r",(\s*[\]}])", r"\1", text)


#: (version, kind) -> mend of the published text.  2.0.0 state.schema has a trailing comma after
#: ``"y"`` in ``nodeStates[].nodePosition.trajectory.controlPoints[].required`` (not JSON: no parser
#: loads it; fixed in 2.1.0).
_MENDS = {("2.0.0", "state"): _strip_trailing_commas}


@dataclass(frozen=True)
class SchemaIssue:
    """One schema violation: where (a dotted path, ``nodes.0.nodePosition.x``) and what."""

    path: str
    message: str


@cache
def schema(kind: str, version: str) -> dict[str, Any]:
    """The schema document of ``kind`` (one of :data:`KINDS`) for ``version`` (:data:`SUPPORTED_VERSIONS`)."""
    if version not in SUPPORTED_VERSIONS or kind not in KINDS:
        raise ValueError(f"no VDA 5050 schema for {kind!r} version {version!r}")
    text = (SCHEMA_DIR / version / f"{kind}.schema").read_text(encoding="utf-8")
    mend = _MENDS.get((version, kind))
    return json.loads(mend(text) if mend else text)


@cache
def _validator(kind: str, version: str) -> Draft202012Validator:
    return Draft202012Validator(schema(kind, version))


def validate(kind: str, message: Any, version: str) -> list[SchemaIssue]:
    """The schema violations of ``message`` as a ``kind`` message of ``version`` (empty: valid).

    At most :data:`MAX_ISSUES` are returned, each message cut to 200 characters, so that a hostile
    message cannot make the answer large.  String formats (``date-time``) are not checked.
    """
    issues = []
    for err in _validator(kind, version).iter_errors(message):
        path = ".".join(str(p) for p in err.absolute_path)
        issues.append(SchemaIssue(path, err.message[:200]))
        if len(issues) >= MAX_ISSUES:
            break
    return issues
