"""The FastAPI application: routers assembled, the pipeline started and stopped in the lifespan."""

from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from estimator.errors import SpinfitError

from ..pipeline import Pipeline, build_pipeline
from ..settings import Settings
from .events import ResultHub
from .routers import coefficients, diagnosis, health, ingest, model, stream

ROUTERS = (health, ingest, coefficients, model, stream, diagnosis)

DESCRIPTION = """Sliding-window identification of a spinning vehicle's aerodynamics from
rate-gyro and accelerometer telemetry. Window results have the `spinfit fit --json`
shape plus the window fields (span, mean flight conditions, how the fit started)."""


def create_app(settings: Settings, pipeline: Pipeline | None = None) -> FastAPI:
    """The REST API of a service.

    Parameters
    ----------
    settings : Settings
    pipeline : Pipeline, optional
        Built (and perhaps opened) beforehand, so that a bad port or file is
        reported before the server starts; default: built from ``settings``
        at start-up.  Either way the lifespan starts it and stops it.
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        p = pipeline if pipeline is not None else build_pipeline(settings)
        hub = ResultHub(asyncio.get_running_loop())
        p.worker.subscribe(hub.publish)
        app.state.pipeline = p
        app.state.hub = hub
        p.start()
        try:
            yield
        finally:
            p.worker.unsubscribe(hub.publish)
            hub.close()
            await asyncio.to_thread(p.stop)

    app = FastAPI(title="spinfit", version="0.1.0", description=DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings

    @app.exception_handler(SpinfitError)
    async def spinfit_error(request: Request, exc: SpinfitError):   # our errors are the caller's input
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    for module in ROUTERS:
        app.include_router(module.router)
    return app
