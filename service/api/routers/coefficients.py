"""``GET /coefficients/latest`` and ``GET /coefficients?since=T``: window results."""

from fastapi import APIRouter, Depends, HTTPException, Query

from ...pipeline import Pipeline
from ...result_model import WindowResultModel
from ..deps import get_pipeline
from ..schemas import CoefficientHistory, Problem

router = APIRouter(prefix="/coefficients", tags=["coefficients"])


# exclude_unset: the parameters carry "tied" only when they are tied, as in ``spinfit fit --json``
@router.get("/latest", response_model=WindowResultModel, response_model_exclude_unset=True,
            responses={404: {"model": Problem}},
            summary="The newest window result (the spinfit fit --json shape plus the window fields)")
def latest(pipeline: Pipeline = Depends(get_pipeline)):
    result = pipeline.worker.latest()
    if result is None:
        w = pipeline.worker.stats()
        raise HTTPException(404, f"no window fitted yet ({w['imu_received']} IMU samples received, "
                                 f"{w['skipped']} windows skipped, {w['failed']} failed)")
    return result.to_dict()


@router.get("", response_model=CoefficientHistory, response_model_exclude_unset=True,
            summary="Window results, oldest first")
def history(pipeline: Pipeline = Depends(get_pipeline),
            since: float | None = Query(None, allow_inf_nan=False,
                                        description="only windows ending after this telemetry time (s)"),
            limit: int | None = Query(None, ge=1, description="at most the newest LIMIT windows")):
    windows = [r.to_dict() for r in pipeline.worker.results(since, limit)]
    return {"since": since, "count": len(windows), "windows": windows}
