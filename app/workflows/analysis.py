"""Run the analysis of one request: the call the command line and the dashboard share."""

from __future__ import annotations

from collections.abc import Callable

from app.formats.request import AnalysisRequest
from kinematics.analysis import analyze
from kinematics.inputs import InputModel
from kinematics.results import UncertaintyResult


def run_analysis(
    request: AnalysisRequest,
    *,
    inputs: InputModel | None = None,
    ndig: int = 2,
    cloud_points: int = 2000,
    progress: Callable[[int], None] | None = None,
) -> UncertaintyResult:
    """Propagate the request's input uncertainty to the stage end point by its method.

    Args:
        request: The checked request (model, SI inputs, method, seed).
        inputs: Replaces ``request.inputs`` (e.g. the recorded encoder distribution);
            the nominal pose must be the request's.
        ndig: Significant digits of the adaptive Monte Carlo tolerance (1 or 2).
        cloud_points: Monte Carlo points kept for display.
        progress: Called with the trials done so far during adaptive Monte Carlo.
    """
    settings = request.settings
    return analyze(
        request.robot,
        request.inputs if inputs is None else inputs,
        settings.method,
        samples=settings.samples,
        seed=request.seed,
        adaptive=settings.adaptive,
        ndig=ndig,
        validate=settings.validate,
        cloud_points=cloud_points,
        progress=progress,
        chain=request.chain,
    )
