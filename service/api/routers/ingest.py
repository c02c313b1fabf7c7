"""``GET /ingest``: decoder counters, samples received, windows fitted and skipped."""

from fastapi import APIRouter, Depends

from ...pipeline import Pipeline
from ..deps import get_pipeline
from ..schemas import Ingest

router = APIRouter(tags=["ingest"])


@router.get("/ingest", response_model=Ingest, summary="What came in and what the worker made of it")
def ingest(pipeline: Pipeline = Depends(get_pipeline)):
    return pipeline.ingest()
