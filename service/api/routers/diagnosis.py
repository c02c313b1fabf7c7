"""``GET /diagnosis``: where the current model fails and which effect would explain it.

Diagnoses the current model on the newest fitted window (refitting that
window first when the model has changed since it was fitted), with
:func:`estimator.diagnosis.diagnose`: the "see where it fails, learn which
effect is missing" step, live; ``POST /model/effects`` is the "add it" step.

One diagnosis runs at a time (a second request meanwhile gets 409), in a
thread of its own (:mod:`..diagnosis_runs`); it is cancelled at its next
screen or refit when its client goes away or the server stops.
"""

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from pydantic import BaseModel, ConfigDict, Field

from estimator.diagnosis.verdict import diagnose
from estimator.errors import SpinfitError
from estimator.fitting.output_error import fit, parameters_for

from ...pipeline import Pipeline
from ...result_model import finite
from ..deps import get_pipeline, require_token
from ..diagnosis_runs import Busy, Cancelled, DiagnosisRuns
from ..schemas import Problem

router = APIRouter(tags=["diagnosis"])


class ChannelDiagnosis(BaseModel):
    model_config = ConfigDict(extra="allow")
    rms: float
    noise_floor: float
    fit_percent: float | None
    at_floor: bool


class CandidateDiagnosis(BaseModel):
    model_config = ConfigDict(extra="allow")
    effect: str
    significant: bool
    delta_bic: float | None
    parameters: dict
    rms_after: dict
    equivalent_to: list[str]


class DiagnosisWindow(BaseModel):
    index: int
    t_start: float
    t_end: float
    refitted: bool = Field(description="the newest window was fitted again, exactly, for the current model "
                                       "(after a model change, a recursive update, or a filter-error fit: the diagnosis "
                                       "starts from an output-error fit)")


class DiagnosisAnswer(BaseModel):
    """The ``spinfit diagnose --json`` object for the newest window."""

    model_config = ConfigDict(extra="allow")
    effects: list[str]
    adequate: bool
    channels: dict[str, ChannelDiagnosis]
    candidates: list[CandidateDiagnosis]
    summary: str
    window: DiagnosisWindow


def runs_of(request: Request) -> DiagnosisRuns:
    """The app's one-at-a-time diagnosis runner, made on first use."""
    state = request.app.state
    runs = getattr(state, "diagnosis_runs", None)
    if runs is None:
        runs = state.diagnosis_runs = DiagnosisRuns()
    return runs


@router.get("/diagnosis", response_model=DiagnosisAnswer, dependencies=[Depends(require_token)],
            responses={401: {"model": Problem}, 409: {"model": Problem}},
            summary="Where the current model fails on the newest window, and which effect explains it "
                    "(with --token, it needs the token: its refits take the fitter's time)")
async def get_diagnosis(request: Request, pipeline: Pipeline = Depends(get_pipeline),
                        max_refits: int | None = Query(None, ge=0, description=(
                            "most candidates to refit; those left are listed with the error "
                            "'not tried: ...' and the model is not called adequate")),
                        time_limit: float | None = Query(None, gt=0, description=(
                            "seconds of wall time for the candidates; those not screened or refitted "
                            "by then are listed with the error 'not tried: cut by the time limit' and "
                            "the model is not called adequate"))) -> dict:
    recent = pipeline.worker.recent()
    if not recent:
        raise HTTPException(409, "no window fitted yet: nothing to diagnose")
    latest = recent[-1]
    model, _, _ = pipeline.worker.model_state()

    settings = pipeline.settings

    def work(progress):
        result = latest.fit
        # a recursive update's outputs are linear models: the diagnosis compares exact fits; and it
        # starts from an output-error fit, whichever method fits the windows
        refitted = (result.model.effects != model.effects or latest.start == "recursive"
                    or result.method != "output-error")
        if refitted:
            result = fit(model, latest.data, parameters_for(model, result.parameters))
        answer = diagnose(model, latest.data, result=result, max_refits=max_refits, time_limit=time_limit,
                          progress=progress, method=settings.method, process_noise=settings.process_noise)
        return answer, refitted

    try:
        run = await runs_of(request).start(work)
        answer, refitted = await run.wait(request.is_disconnected)
    except Busy as exc:
        raise HTTPException(409, str(exc)) from None
    except Cancelled:
        raise HTTPException(499, "the client went away: the diagnosis was cancelled") from None
    except SpinfitError as exc:
        raise HTTPException(409, f"diagnosis failed: {exc}") from None
    out = finite(answer.to_dict())
    out["window"] = {"index": latest.index, "t_start": latest.t_start, "t_end": latest.t_end,
                     "refitted": refitted}
    return out
