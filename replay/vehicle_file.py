"""Vehicle files: a JSON object with the ``vehicle`` metadata keys."""

from __future__ import annotations

import json
from pathlib import Path

from estimator.data import Vehicle
from estimator.errors import DataError

from .errors import RecordingError
from .json_file import read_json

KEYS = ("mass", "inertia_lateral", "inertia_roll", "diameter", "ref_area")
"""The vehicle file's numbers (SI units), as the recording's ``vehicle`` record names them."""


def load_vehicle(path) -> Vehicle:
    """Read a vehicle file (``mass``, ``inertia_lateral``, ``inertia_roll``,
    ``diameter``, ``ref_area``, SI units); a ``{"vehicle": {...}}`` wrapper,
    as in a scenario file, is accepted too.  The format: ``docs/vehicle-file.md``.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Vehicle

    Examples
    --------
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> from replay import load_vehicle
    >>> path = Path(tempfile.mkdtemp()) / "vehicle.json"
    >>> _ = path.write_text(json.dumps({"mass": 34.0, "inertia_lateral": 30.0, "inertia_roll": 0.17,
    ...                                 "diameter": 0.157, "ref_area": 0.0194}))
    >>> load_vehicle(path).mass
    34.0
    >>> _ = path.write_text('{"mass": 34.0}')
    >>> load_vehicle(path)                        # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    replay.errors.RecordingError: vehicle file ...: vehicle is missing inertia_lateral, ...
    >>> _ = path.write_text('{"mass": true, "inertia_lateral": 30, "inertia_roll": 0.17, "diameter": 0.157, '
    ...                     '"ref_area": 0.0194}')
    >>> load_vehicle(path)                        # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    replay.errors.RecordingError: vehicle file ...: mass = true is not a number
    >>> _ = path.write_text('{"mass": 30, "inertia_lateral": 0, "inertia_roll": 0.17, "diameter": 0.157, '
    ...                     '"ref_area": 0.0194}')
    >>> load_vehicle(path)                        # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    replay.errors.RecordingError: vehicle file ...: vehicle inertia_lateral = 0.0: expected a positive number
    """
    path = Path(path)
    doc = read_json(path, "vehicle file")
    if isinstance(doc, dict) and isinstance(doc.get("vehicle"), dict):
        doc = doc["vehicle"]
    if not isinstance(doc, dict):
        raise RecordingError(f"vehicle file {path} must hold a JSON object")
    known = set(KEYS) | {"notes", "source"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise RecordingError(f"vehicle file {path}: unknown key(s) {', '.join(map(json.dumps, unknown))} (expected "
                             f"{', '.join(KEYS)}, and optionally notes and source)")
    for k in KEYS:
        if k in doc and (isinstance(doc[k], bool) or not isinstance(doc[k], (int, float))):
            raise RecordingError(f"vehicle file {path}: {k} = {json.dumps(doc[k])} is not a number")
    try:
        return Vehicle.from_mapping(doc)
    except DataError as exc:
        raise RecordingError(f"vehicle file {path}: {exc}") from None
