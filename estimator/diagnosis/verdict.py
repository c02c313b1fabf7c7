"""Model discovery: where the model fails, which effect is missing, in words.

:func:`diagnose` fits (or takes) the current model, analyses its residuals
(:mod:`.residuals`), ranks every missing catalog effect by what it explains
(:mod:`.candidates`) and says what the evidence is.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..data import CHANNEL_UNITS, CHANNELS, GROUPS, FlightData
from ..errors import DataError
from ..fitting.checks import missed_oscillation
from ..fitting.filter_error import METHODS, PROCESS_NOISE_KINDS
from ..fitting.noise import noise_floor
from ..fitting.output_error import fit
from ..fitting.result import FitResult
from ..model import effects as catalog
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..prediction.filter import applies
from ..threads import single_blas_thread
from .afresh import afresh
from .candidates import TIME_CUT, Candidate, rank, unidentified, untried
from .process_noise import ProcessNoiseCheck, check_process_noise
from .residuals import ResidualAnalysis, analyse

GROUP_WORDS = {"gyro": "the gyros (q, r)", "accel": "the accelerometers (ay, az)"}


@dataclass(frozen=True)
class Diagnosis:
    """What is wrong with a fit, and what would fix it.

    Attributes
    ----------
    result : FitResult
        The fit diagnosed.
    analysis : ResidualAnalysis
    candidates : tuple of Candidate
        Best first.
    at_floor : dict
        Channel -> residual RMS within the noise floor's tolerance.
    tolerance : float
        Relative excess over the floor still counted as "at the floor".
    adequate : bool
    unidentified : tuple of str
        Parameters of the current model the data do not determine.
    evidence : tuple of str
        One sentence per finding.
    summary : str
    method : str
        ``"output-error"``, or ``"filter-error"``: the candidates judged by the filter-error
        likelihood too, and process noise weighed against a missing effect (``process_noise``).
    process_noise : ProcessNoiseCheck or None
        With ``"filter-error"``: :class:`~estimator.diagnosis.process_noise.ProcessNoiseCheck`.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim"])                     # the standard scheme: ideal sensors
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> result = fit(model, data, params)
    >>> from estimator import diagnose
    >>> d = diagnose(model, data, result=result, candidates=["gyro_dynamics"])
    >>> "gyro_dynamics explains it: rate gyros lag the motion" in d.summary
    True
    >>> sorted(d.to_dict())[:4]
    ['adequate', 'candidates', 'channels', 'cross_correlation']
    """

    result: FitResult
    analysis: ResidualAnalysis
    candidates: tuple[Candidate, ...]
    at_floor: dict
    tolerance: float
    adequate: bool
    unidentified: tuple[str, ...]
    evidence: tuple[str, ...]
    summary: str
    method: str = "output-error"
    process_noise: ProcessNoiseCheck | None = None

    @property
    def best(self) -> Candidate | None:
        """The most explanatory significant candidate, if any (with ``"filter-error"``: the most
        significant by the filter-error likelihood, its output-error refit, where the filter-error fit
        converged)."""
        if self.process_noise is not None and self.process_noise.result.converged:
            b = self.process_noise.best
            return None if b is None else next(c for c in self.candidates if c.effect == b.effect)
        return next((c for c in self.candidates if c.significant), None)

    def to_dict(self) -> dict:
        a = self.analysis
        return {
            "effects": list(self.result.model.effects),
            "adequate": self.adequate,
            "channels": {c: {"rms": ch.rms, "noise_floor": ch.noise_floor, "fit_percent": ch.fit_percent,
                             "excess": ch.excess, "at_floor": self.at_floor[c], "offset": ch.offset,
                             "offset_sigma": ch.offset_sigma, "amplitude_exponent": ch.amplitude_exponent,
                             "whiteness_p": ch.whiteness_p,
                             "peaks": [{"omega": p.omega, "power_ratio": p.power_ratio, "label": p.label}
                                       for p in ch.peaks],
                             "rms_history": ch.rms_history.tolist()}
                         for c, ch in a.channels.items()},
            "span_times": a.span_times.tolist(),
            "modes": [{"name": m.name, "omega": m.omega, "damping": m.damping} for m in a.modes],
            "mode_gains": [{"mode": g.mode, "channel": g.channel, "ratio": g.ratio,
                            "phase_deg": g.phase_deg, "weight": g.weight} for g in a.gains],
            "cross_correlation": a.cross_correlation,
            "candidates": [c.to_dict() for c in self.candidates],
            "unidentified": list(self.unidentified),
            "evidence": list(self.evidence),
            "summary": self.summary,
            "fit": self.result.to_dict(),
            "method": self.method,
            "process_noise": None if self.process_noise is None else self.process_noise.to_dict(),
        }

    def report(self) -> str:
        a = self.analysis
        lines = [f"model: {self.result.model}", "",
                 f"{'channel':<8}{'rms':>11}{'floor':>11}{'x floor':>9}{'fit %':>8}{'offset':>11}"
                 f"{'amp exp':>9}{'white p':>9}"]
        for c, ch in a.channels.items():
            exp = "-" if ch.amplitude_exponent is None else f"{ch.amplitude_exponent:.1f}"
            lines.append(f"{c:<8}{ch.rms:>11.4g}{ch.noise_floor:>11.4g}{ch.excess:>9.2f}"
                         f"{ch.fit_percent:>8.2f}{ch.offset:>11.3g}{exp:>9}{ch.whiteness_p:>9.2g}")
        if a.modes:
            lines.append("modes (body axes): " + ", ".join(
                f"{m.name} {m.omega:.1f} rad/s ({m.hz:.1f} Hz, damping {m.damping:.2f} 1/s)" for m in a.modes))
        if self.candidates:
            floors = {c: ch.noise_floor for c, ch in a.channels.items()}
            lines += ["", f"{'candidate':<20}{'signif.':>8}{'x floor':>9}{'dBIC':>10}  {'from':<8}"
                          f"{'rms after (q, r, ay, az)':<34}parameters"]
            for c in self.candidates:
                if c.error is not None:
                    what = "not tried" if untried(c) else "failed"
                    lines.append(f"{c.effect:<20}{what:>8}{'':>9}{'':>10}  {c.error}")
                    continue
                rms = ", ".join(f"{v:.3g}" for v in c.rms_after.values())
                pars = ", ".join(f"{k}={v:.4g}±{s:.2g}" for k, (v, s) in c.parameters.items())
                eq = f"  ~ equivalent to {', '.join(c.equivalent_to)}" if c.equivalent_to else ""
                unid = f"  (not identified: {', '.join(c.unidentified)})" if c.unidentified else ""
                unid += f"  (at a bound: {', '.join(c.at_bound)})" if c.at_bound else ""
                unid += f"  (implausible: {c.implausible})" if c.implausible else ""
                lines.append(f"{c.effect:<20}{'yes' if c.significant else 'no':>8}{excess_after(c, floors):>9.3g}"
                             f"{c.delta_bic:>10.1f}  {'refit' if c.refitted else 'screen':<8}"
                             f"{rms:<34}{pars}{eq}{unid}".rstrip())
            lines.append("(significant first, then by x floor: the residual RMS after adding the effect over "
                         "the noise floor, geometric mean over the channels; 'screen': the score test turned "
                         "it away, no refit)")
        pn = self.process_noise
        if pn is not None:
            lines += ["", "by the filter-error likelihood (process noise: " + ", ".join(pn.process_noise) + ")",
                      f"{'':<20}{'signif.':>8}{'dBIC':>10}{'converged':>11}",
                      f"{'process noise':<20}{'yes' if pn.significant else 'no':>8}{pn.delta_bic:>10.1f}"
                      f"{'yes' if pn.result.converged else 'no':>11}"]
            for c in pn.candidates:
                if c.error is not None:
                    lines.append(f"{c.effect:<20}{'failed':>8}{'':>10}  {c.error}")
                    continue
                lines.append(f"{c.effect:<20}{'yes' if c.significant else 'no':>8}{c.delta_bic:>10.1f}"
                             f"{'yes' if c.result.converged else 'no':>11}")
            lines.append("independent samples over samples, output error's residuals -> the filter's "
                         "innovations: " + ", ".join(f"{ch} {a:.2f} -> {b:.2f}" for ch, (a, b) in pn.independence.items()))
        lines += ["", self.summary]
        return "\n".join(lines)


def excess_after(candidate: Candidate, floors: dict) -> float:
    """The residual RMS after adding ``candidate`` over the noise floor, geometric mean over the
    channels (``floors``: channel -> floor): the order of the table, within significant and not."""
    rms = candidate.rms_after
    if not rms:
        return float("nan")
    return float(np.exp(np.mean([np.log(max(v, 1e-300) / floors[c]) for c, v in rms.items()])))


def _group_gain(analysis: ResidualAnalysis, group: str, mode: str):
    """Energy-weighted mean phase and ratio of a group's channels at a mode."""
    gs = [analysis.gain(mode, CHANNELS[c]) for c in GROUPS[group]]
    gs = [g for g in gs if g is not None and g.weight > 0.05]
    if not gs:
        return None
    w = np.array([g.weight for g in gs])
    phase = float(np.sum(w * [g.phase_deg for g in gs]) / w.sum())
    ratio = float(np.sum(w * [g.ratio for g in gs]) / w.sum())
    return phase, ratio


def _fmt(v: float, s: float | None, unit: str) -> str:
    unit = "" if unit == "-" else f" {unit}"
    return f"{v:.4g} ± {s:.2g}{unit}" if s is not None else f"{v:.4g}{unit}"


def _evidence(analysis: ResidualAnalysis, at_floor: dict, span: float) -> list[str]:
    """One sentence per finding; ``span`` (s) is the window's length.

    A mode that completes less than one cycle in the window gives no phase
    or amplitude evidence (its "lag" would be a fit to a fraction of a cycle).
    """
    out = []
    cycling = [m for m in analysis.modes if m.omega * span >= 2 * np.pi]
    slow = [m for m in analysis.modes if m not in cycling]
    if slow:
        out.append("the model's " + " and ".join(f"{m.name} mode ({m.hz:.2f} Hz)" for m in slow)
                   + (" completes" if len(slow) == 1 else " complete")
                   + " less than one cycle in the window: no phase evidence there")
    high = [c for c in CHANNELS if not at_floor[c]]
    if high:
        out.append("residuals above the noise floor on " + ", ".join(
            f"{c} ({analysis.channels[c].excess:.2f}x)" for c in high)
            + ("; " + ", ".join(c for c in CHANNELS if at_floor[c]) + " at the floor"
               if len(high) < 4 else ""))
    for g in GROUPS:
        if all(at_floor[CHANNELS[c]] for c in GROUPS[g]):
            continue
        parts = []
        for m in cycling:
            pg = _group_gain(analysis, g, m.name)
            if pg is None:
                continue
            phase, ratio = pg
            if abs(phase) < 1.0 and abs(ratio - 1) < 0.01:
                continue
            way = "lag" if phase < 0 else "lead"
            parts.append(f"{way} the model by {abs(phase):.1f} deg at the {m.name} mode "
                         f"({m.omega:.0f} rad/s), amplitude {ratio:.3f}")
        if parts:
            out.append(f"{GROUP_WORDS[g]} " + "; ".join(parts))
    for c, ch in analysis.channels.items():
        if at_floor[c]:
            continue
        if ch.offset_sigma > 0 and abs(ch.offset) > 4 * ch.offset_sigma and abs(ch.offset) > 0.2 * ch.noise_floor:
            out.append(f"{c} has a constant offset of {ch.offset:.3g} {CHANNEL_UNITS[c]} "
                       f"({abs(ch.offset) / ch.offset_sigma:.0f} sigma)")
    exps = {c: ch.amplitude_exponent for c, ch in analysis.channels.items()
            if not at_floor[c] and ch.amplitude_exponent is not None}
    if exps:
        mean = float(np.mean(list(exps.values())))
        if mean > 1.8:
            out.append(f"the residual grows as the motion's amplitude to the power {mean:.1f} "
                       "(a nonlinear term)")
        elif 0.6 < mean <= 1.8:
            out.append(f"the residual grows in proportion to the motion (power {mean:.1f}: a linear misfit)")
    for c, ch in analysis.channels.items():
        if at_floor[c]:
            continue
        at_modes = [p for p in ch.peaks if p.label.endswith("mode")]
        if at_modes:
            out.append(f"{c} residual spectrum peaks at " + ", ".join(
                f"the {p.label} ({p.omega:.0f} rad/s, {p.power_ratio:.0f}x the floor)" for p in at_modes))
    return out


def _conclusion(cands, at_floor, unid) -> tuple[str, bool]:
    text, adequate = _verdict(cands, at_floor, unid)
    left = [c for c in cands if untried(c)]
    if left:   # a verdict on part of the catalog is not a verdict on the model
        why = "the time limit cut the diagnosis" if any(c.error == TIME_CUT for c in left) \
            else "the refit budget was spent"
        late = f"{why} before {', '.join(c.effect for c in left)} could be tried"
        if adequate:
            text = ("residuals are at the noise floor on every channel and none of the candidates "
                    f"tried is significant, but {late}: the model is not shown adequate")
        else:
            text = text.rstrip(".") + f"; {late}"
        adequate = False
    return text, adequate


def _filter_conclusion(check: ProcessNoiseCheck, cands, text: str, adequate: bool) -> tuple[str, bool]:
    """The conclusion when the candidates are judged by the filter-error likelihood too."""
    if not check.result.converged:                  # output error's verdict stands
        return text.rstrip(".") + "; " + check.sentence(), adequate
    if check.best is not None:
        return check.sentence(), False
    if check.significant:
        left = [c.effect for c in cands if untried(c)]
        if left:
            return check.sentence() + f"; but {', '.join(left)} could not be tried", False
        return check.sentence(), True
    return text.rstrip(".") + "; " + check.sentence(), adequate


def _verdict(cands, at_floor, unid) -> tuple[str, bool]:
    sig = [c for c in cands if c.significant]
    floor_ok = all(at_floor.values())
    if not sig:
        if floor_ok:
            text = ("residuals are at the noise floor on every channel and no candidate effect is "
                    "significant: the model is adequate")
            return text + (f" (the data do not identify {', '.join(unid)})" if unid else "") + ".", True
        return ("residuals are above the noise floor but no catalog effect explains them "
                "significantly: the missing physics is outside the catalog, or the noise is "
                "not white"), False
    best = sig[0]
    cls = catalog.REGISTRY[best.effect]
    pars = ", ".join(f"{k} = {_fmt(v, s, p.unit)}" for (k, (v, s)), p in
                     zip(best.parameters.items(), cls.parameters))
    rms = ", ".join(f"{v:.3g}" for v in best.rms_after.values())
    equiv = [e for e in best.equivalent_to]
    if equiv:
        text = (f"{', '.join([best.effect] + equiv)} explain the data equally well and the data "
                f"cannot tell them apart; {best.effect}: {cls.summary} ({pars}), "
                f"dBIC {best.delta_bic:.0f}, rms after (q, r, ay, az) {rms}")
    else:
        text = (f"{best.effect} explains it: {cls.summary} ({pars}); dBIC {best.delta_bic:.0f}, "
                f"rms after (q, r, ay, az) {rms}")
    if best.unidentified:
        text += f"; but the data do not identify {', '.join(best.unidentified)}"
    others = [c for c in sig[1:] if c.effect not in equiv]
    if others:
        text += ". Weaker, also significant: " + ", ".join(f"{c.effect} (dBIC {c.delta_bic:.0f})" for c in others)
    return text, False


@single_blas_thread
def diagnose(model: Model, data: FlightData, params: ParameterSet | None = None, *,
             result: FitResult | None = None, candidates=None, screening: bool = True,
             max_refits: int | None = None, time_limit: float | None = None, progress=None,
             executor=None, step: int | None = None, method: str = "output-error",
             process_noise: tuple[str, ...] = PROCESS_NOISE_KINDS) -> Diagnosis:
    """Diagnose ``model`` on ``data``.

    Every missing candidate is screened by a score test at the fit's solution and the
    promising ones are refitted (:func:`estimator.diagnosis.candidates.rank`); where the fit
    has no mode at the measured oscillation, every candidate is also fitted from the frequency
    start (:mod:`estimator.diagnosis.afresh`).  The result
    depends on the data alone: not on the machine, its load or the order the refits finish in.

    Parameters
    ----------
    model : Model
    data : FlightData
    params : ParameterSet, optional
        Starting values and status for the fit (ignored when ``result`` is given).
    result : FitResult, optional
        An existing fit of ``model`` to ``data``.
    candidates : iterable of str, optional
        Effects to try (default: every catalog effect not in the model).
    screening : bool
        False refits every candidate, whatever its screen says (slower; for checking the screen).
    max_refits : int, optional
        Most candidates to refit; those left are named as untried, and the model is then not
        called adequate.
    time_limit : float, optional
        Seconds of wall time for the candidates; those not screened or refitted by then are
        named as untried (cut by the time limit), and the model is then not called adequate.
        The result then depends on the machine's speed.
    progress : callable, optional
        Called with an :class:`~estimator.diagnosis.progress.Progress` after each screen and
        each refit; an exception it raises stops the diagnosis.
    executor : concurrent.futures.Executor, optional
        Runs the refits, e.g. a ``ProcessPoolExecutor`` to run them in parallel.
    step : int, optional
        The :func:`estimator.auto` step this diagnosis belongs to (for the progress reports).
    method : {"output-error", "filter-error"}
        ``"filter-error"`` also fits the model by filter error, weighs process noise against a
        missing effect and judges output error's significant candidates by the filter-error
        likelihood (:mod:`estimator.diagnosis.process_noise`); the model must be linear.
    process_noise : tuple of str
        With ``"filter-error"``: the kinds of process noise estimated (both by default).

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> model = Model(["trim"])                     # the standard scheme: ideal sensors
    >>> params = model.default_parameters().fixed("Cmq", -20.0).fixed("Cy0", 0.0).fixed("Cz0", 0.0)
    >>> result = fit(model, data, params)
    >>> from estimator import diagnose
    >>> d = diagnose(model, data, result=result, candidates=["gyro_dynamics", "accel_bias"])
    >>> d.adequate, d.best.effect
    (False, 'gyro_dynamics')
    >>> {c: round(ch.excess) for c, ch in d.analysis.channels.items()}      # rms over the noise floor
    {'q': 94, 'r': 81, 'ay': 118, 'az': 88}
    """
    if method not in METHODS:
        raise DataError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    why = applies(model, data) if method == "filter-error" else None
    if why:
        raise DataError(why)
    result = result or fit(model, data, params)
    floor = noise_floor(data.y)
    analysis = analyse(model, result.parameters, data, result.prediction, floor=floor)
    tol = 0.05 + 3 * analysis.noise_floor_precision
    at_floor = {c: bool(ch.rms <= (1 + tol) * ch.noise_floor) for c, ch in analysis.channels.items()}
    fast = analysis.modes[0].omega if analysis.modes else 60.0
    lags = {}
    for g in GROUPS:
        pg = _group_gain(analysis, g, "fast") if analysis.modes else None
        if pg is not None:
            lags[g] = pg[0]
    deadline = None if time_limit is None else time.monotonic() + time_limit
    cands = rank(model, data, result, fast, effects=candidates, lags=lags, screening=screening,
                 max_refits=max_refits, deadline=deadline, progress=progress, executor=executor, step=step)
    cands = afresh(model, data, result, cands, fast, executor, deadline, progress, step)
    unid = unidentified(result)
    warnings = list(result.warnings)
    missed = missed_oscillation(result, data)     # also for fits made without fit()'s checks
    if missed and missed not in warnings:
        warnings.append(missed)
    warned = [f"the fit itself warns: {'; '.join(warnings)}"] if warnings else []
    evidence = warned + _evidence(analysis, at_floor, float(data.t[-1] - data.t[0]))
    conclusion, adequate = _conclusion(cands, at_floor, unid)
    check = None
    if method == "filter-error":
        check = check_process_noise(data, result, cands, tuple(process_noise))
        conclusion, adequate = _filter_conclusion(check, cands, conclusion, adequate)
    summary = "; ".join(evidence + [conclusion]) if evidence else conclusion
    summary = summary[0].upper() + summary[1:]
    if not summary.endswith("."):
        summary += "."
    return Diagnosis(result, analysis, cands, at_floor, tol, adequate, unid, tuple(evidence), summary, method, check)


