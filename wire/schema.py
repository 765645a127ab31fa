"""The JSON Schemas (draft 2020-12) of the payloads, in ``wire/schemas/``, with example payloads used
as test vectors in ``wire/schemas/examples/``."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from wire.errors import ProtocolError

SCHEMA_DIR = Path(__file__).with_name("schemas")
EXAMPLES_DIR = SCHEMA_DIR / "examples"
SCHEMA_NAMES = ("pose", "cmd", "reference", "cancel", "telemetry", "status", "stats")


def load_schema(name: str) -> dict:
    """The JSON Schema (draft 2020-12) of payload ``name`` (one of :data:`SCHEMA_NAMES`)."""
    if name not in SCHEMA_NAMES:
        raise ProtocolError("schema", f"unknown payload {name!r}; one of {SCHEMA_NAMES}")
    return json.loads((SCHEMA_DIR / f"{name}.schema.json").read_text())


def validate_schema(name: str, obj: Any) -> None:
    """Validate ``obj`` against the JSON Schema of ``name``; raise :class:`ProtocolError` if invalid."""
    import jsonschema  # lazy: only tests and the service use it

    try:
        jsonschema.validate(obj, load_schema(name), cls=jsonschema.Draft202012Validator)
    except jsonschema.ValidationError as exc:
        parts = [str(p) for p in exc.absolute_path]
        if exc.validator == "required":
            missing = re.match(r"'([^']+)'", exc.message)
            if missing:
                parts.append(missing.group(1))
        raise ProtocolError(".".join(parts), exc.message) from exc
