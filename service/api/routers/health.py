"""``GET /health``: status, uptime, source, model."""

from fastapi import APIRouter, Depends

from ...pipeline import Pipeline
from ..deps import get_pipeline
from ..schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Is the service working, and on what")
def health(pipeline: Pipeline = Depends(get_pipeline)):
    return pipeline.health()
