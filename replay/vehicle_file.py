"""Vehicle files: a JSON object with the ``vehicle`` metadata keys."""

from __future__ import annotations

import json
from pathlib import Path

from estimator.errors import DataError
from estimator.vehicle import Vehicle

from .errors import RecordingError


def load_vehicle(path) -> Vehicle:
    """Read a vehicle file (``mass``, ``inertia_lateral``, ``inertia_roll``,
    ``diameter``, ``ref_area``, SI units); a ``{"vehicle": {...}}`` wrapper,
    as in a scenario file, is accepted too."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise RecordingError(f"vehicle file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"cannot read vehicle file {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise RecordingError(f"vehicle file {path} is not JSON (line {exc.lineno}: {exc.msg})") from None
    if isinstance(doc, dict) and isinstance(doc.get("vehicle"), dict):
        doc = doc["vehicle"]
    if not isinstance(doc, dict):
        raise RecordingError(f"vehicle file {path} must hold a JSON object")
    try:
        return Vehicle.from_mapping(doc)
    except DataError as exc:
        raise RecordingError(f"vehicle file {path}: {exc}") from None
