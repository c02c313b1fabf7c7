"""``GET /diagnosis``: which effect the model is missing, on the newest window.

The slot for ``estimator.diagnosis.diagnose`` (issue 5).  Until that module
can be imported this answers 503.  The hook it uses is
:meth:`service.worker.WindowWorker.recent`: the newest window results with
their fit and data.
"""

from fastapi import APIRouter, Depends, HTTPException

from estimator.errors import SpinfitError

from ...pipeline import Pipeline
from ...result_model import finite
from ..deps import get_pipeline
from ..schemas import Problem

try:
    from estimator.diagnosis import diagnose
except ImportError:           # not built yet
    diagnose = None

router = APIRouter(tags=["diagnosis"])


@router.get("/diagnosis", responses={409: {"model": Problem}, 503: {"model": Problem}},
            summary="Where the current model fails on the newest window and which effect would explain it")
def get_diagnosis(pipeline: Pipeline = Depends(get_pipeline)) -> dict:
    if diagnose is None:
        raise HTTPException(503, "diagnosis not available yet (estimator.diagnosis cannot be imported)")
    recent = pipeline.worker.recent()
    if not recent:
        raise HTTPException(409, "no window fitted yet: nothing to diagnose")
    latest = recent[-1]
    try:
        result = diagnose(latest.fit.model, latest.data, result=latest.fit)
    except SpinfitError as exc:
        raise HTTPException(409, f"diagnosis failed: {exc}") from None
    out = finite(result.to_dict())
    out["window"] = {"index": latest.index, "t_start": latest.t_start, "t_end": latest.t_end}
    return out
