"""``GET /stream``: window results as Server-Sent Events (event ``window``, id = result index)."""

from collections.abc import AsyncIterable

from fastapi import APIRouter, Depends, Query, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent

from ...pipeline import Pipeline
from ..deps import get_pipeline

router = APIRouter(tags=["stream"])


@router.get("/stream", response_class=EventSourceResponse,
            summary="Window results as they are fitted (Server-Sent Events)",
            description="Each event is `event: window`, `id: <index>`, `data: <the /coefficients/latest JSON>`. "
                        "With `since=T` the windows already fitted that end after T come first.")
async def stream(request: Request, pipeline: Pipeline = Depends(get_pipeline),
                 since: float | None = Query(None, allow_inf_nan=False,
                                             description="first send the windows ending after T (s)")
                 ) -> AsyncIterable[ServerSentEvent]:
    hub = request.app.state.hub
    queue = hub.subscribe()                 # before the backlog: nothing falls between the two
    last = -1
    try:
        if since is not None:
            for r in pipeline.worker.results(since):
                last = r.index
                yield ServerSentEvent(data=r.to_dict(), event="window", id=str(r.index))
        while True:
            data = await queue.get()
            if data is None:                # the service is shutting down
                return
            if data["index"] <= last:
                continue
            last = data["index"]
            yield ServerSentEvent(data=data, event="window", id=str(data["index"]))
    finally:
        hub.unsubscribe(queue)
