"""Response and request models of the REST API (the window result's is in ``service.result_model``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from ..result_model import WindowResultModel


class SourceStatus(BaseModel):
    kind: Literal["serial", "replay"]
    name: str = Field(description="serial port or recording path")
    state: Literal["not started", "running", "connected", "reconnecting", "ended", "failed", "stopped"]
    error: str | None = None
    last_event: str | None = Field(None, description="the source's latest event (port lost, reopened...)")


class ModelSummary(BaseModel):
    effects: list[str]
    version: int = Field(description="increments with every model change")
    description: str


class WorkerStatus(BaseModel):
    running: bool
    busy: bool = Field(description="a fit is in progress")
    last_error: str | None = None


class RerunStatus(BaseModel):
    target: str
    active: bool
    error: str | None = None


class Event(BaseModel):
    time: float = Field(description="Unix time (s)")
    level: Literal["info", "warning", "error"]
    message: str


class Health(BaseModel):
    """Is the service working, and on what."""

    status: Literal["ok", "degraded", "stopped"] = Field(
        description="degraded: the source is lost or failed, or the worker stopped")
    uptime_s: float
    source: SourceStatus
    model: ModelSummary
    worker: WorkerStatus
    rerun: RerunStatus
    record: str | None = Field(None, description="the --record file")
    events: list[Event] = Field(description="the latest service events")


class IngestSource(BaseModel):
    kind: Literal["serial", "replay"]
    name: str
    state: str
    counters: dict[str, int] = Field(description=(
        "serial: the decoder counters (imu_frames, flight_frames, crc_errors, bad_lengths, truncated, "
        "resyncs, bytes_skipped, imu_lost, flight_lost, ..., bytes_in) and the reader's (dropped, "
        "disconnects, reconnects, bytes_read); replay: imu_frames, flight_frames, bad_messages"))


class IngestSamples(BaseModel):
    imu_received: int
    imu_rejected: int = Field(description="non-finite values or times not after the previous sample")
    flight_received: int
    flight_rejected: int
    imu_buffered: int = Field(description="IMU samples held for windows not yet fitted")
    flight_buffered: int
    first_t: float | None = Field(None, description="first IMU time of the stream (s)")
    last_t: float | None = Field(None, description="newest IMU time (s)")


class IngestWindows(BaseModel):
    fitted: int
    skipped: int = Field(description="complete windows dropped because the worker was behind real time")
    failed: int = Field(description="windows that could not be fitted (see /health events)")
    pending: int = Field(description="complete windows waiting for the worker")
    warm: int
    cold: int
    recursive: int = Field(0, description="windows updated recursively (--estimator recursive)")
    fallbacks: int = Field(description="warm starts abandoned for a fresh fit, recursive updates for an exact one")
    restarts: int = Field(description="times the sender's clock went back (a new stream)")


class Ingest(BaseModel):
    """What came in and what the worker made of it."""

    source: IngestSource
    samples: IngestSamples
    windows: IngestWindows
    record: dict[str, int] | None = Field(None, description="messages written to the --record file")


class CoefficientHistory(BaseModel):
    """One page of window results, oldest first."""

    since: float | None = Field(description="the since asked for")
    after: int | None = Field(None, description="the after asked for")
    count: int = Field(description="results on this page")
    next_after: int = Field(description="the after of the next page: the index of the last result on this "
                                        "one (or the after asked for when the page is empty; -1 before any)")
    more: bool = Field(False, description="more results match already: ask for the next page at once")
    first_held: int = Field(0, description="the index of the oldest result the service still holds (it keeps the "
                                           "newest --history results; the older ones are gone)")
    missed: int | None = Field(0, description="results after the after asked for (or from the first, without after) "
                                              "that the service no longer holds; null when asked by since alone")
    windows: list[WindowResultModel]


class ModelParameter(BaseModel):
    name: str
    effect: str = Field(description="'base' (rigid body) or the effect that declares it")
    value: float = Field(description="starting value for a fresh fit (SI unit)")
    free: bool
    tied: str | None = None
    unit: str
    bounds: list[float | None]
    description: str


class ModelInfo(BaseModel):
    """The model the next window is fitted with."""

    effects: list[str]
    description: str
    version: int
    free: list[str]
    fixed: list[str]
    parameters: list[ModelParameter]
    available_effects: list[str] = Field(description="every catalog effect name")


class EffectRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"effect": "gyro_bias"}]})

    effect: str = Field(description="a catalog effect name (GET /model lists them)")


class Problem(BaseModel):
    detail: str
