"""``GET /coefficients/latest`` and ``GET /coefficients?since=T&after=I&limit=N``: window results.

The history pages forwards: each answer holds the oldest results that match,
and ``next_after`` is the ``after`` of the next page (the index of the last
result given); ``more`` says whether more results match already.
"""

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
            summary="Window results, oldest first, a page at a time")
def history(pipeline: Pipeline = Depends(get_pipeline),
            since: float | None = Query(None, allow_inf_nan=False,
                                        description="only windows ending after this telemetry time (s)"),
            after: int | None = Query(None, ge=-1, description=(
                "only results whose index is after this one: the next_after of the previous page")),
            limit: int | None = Query(None, ge=1, le=10_000, description="at most the first LIMIT results that match")):
    page, first = pipeline.worker.page(since, None if limit is None else limit + 1, after)
    more = limit is not None and len(page) > limit
    page = page[:limit] if limit is not None else page
    windows = [r.to_dict() for r in page]
    cursor = page[-1].index if page else (after if after is not None else -1)
    wanted = 0 if after is None else after + 1          # the first index the client has not seen
    missed = None if since is not None and after is None else max(0, first - wanted)
    return {"since": since, "after": after, "count": len(windows), "next_after": cursor, "more": more,
            "first_held": first, "missed": missed, "windows": windows}
