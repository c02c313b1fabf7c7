"""Model outputs and their exact sensitivities for one set of parameters: the dispatcher.

Constant conditions and uniform sampling take one transition matrix
(:mod:`.constant`); other linear models the exact propagation with the
system held over each interval at its mean (:mod:`.varying`); models with a
nonlinear effect the exponential integrator (:mod:`.nonlinear`).
"""

from __future__ import annotations

import numpy as np

from ..data import FlightData
from ..model.model import Model
from ..model.parameters import ParameterSet
from ..threads import single_blas_thread
from . import constant
from .nonlinear import predict_nonlinear
from .outputs import Prediction
from .reuse import Reuse
from .varying import propagate_linear


@single_blas_thread
def predict(model: Model, pset: ParameterSet, data: FlightData, theta=None,
            jacobian: bool = True, guess: np.ndarray | None = None,
            reuse: Reuse | None = None) -> Prediction:
    """Outputs (and sensitivities) of ``model`` with free values ``theta``.

    Parameters
    ----------
    model : Model
    pset : ParameterSet
        Fixed values, ties and which parameters are free.
    data : FlightData
        Time grid and flight conditions (the measurements are not used).
    theta : ndarray, optional
        Free parameter vector (defaults to the values in ``pset``).
    jacobian : bool
        Compute ``d y / d theta`` too.
    guess : ndarray (N, nz), optional
        A nearby state history (``Prediction.states``) to start the
        nonlinear path's iterations from, on its refined grid or on the data's
        (interpolated onto the refined one: a linear model's states near a
        nonlinear one's); ignored by linear models, and where its states are
        not the model's.
    reuse : Reuse, optional
        Keeps the propagation of a prediction without the Jacobian, and
        hands it to one with it at the same ``theta`` (linear models in
        varying conditions); the results are the same to rounding.

    Examples
    --------
    >>> from estimator import Model, fit
    >>> from recordings import bundled
    >>> from replay import read_recording
    >>> rec = read_recording(bundled("table1_noisy.mcap"))
    >>> data = rec.flight_data()
    >>> from estimator import predict
    >>> model = Model(["gyro_dynamics"])
    >>> params = model.default_parameters().with_values({"Cma": -1.1, "Cza": -1.45, "w0": 10.0, "q0": -10.0})
    >>> out = predict(model, params, data)          # the gyros start in steady state with the motion
    >>> out.y[0].round(3).tolist()
    [-6.088, -4.389, 0.0, -9.111]
    >>> predict(model, params, data, jacobian=False).jac is None
    True
    """
    theta = pset.vector() if theta is None else np.asarray(theta, dtype=float)
    if not model.linear:
        return predict_nonlinear(model, pset, data, theta, jacobian, guess)
    if constant.applies(model, data):
        y, jac, z, S = constant.predict_constant(model, pset, data, theta, jacobian)
        return Prediction(y, jac, pset.free_names, z, S)
    return propagate_linear(model, pset, data, theta, jacobian, reuse=reuse)

