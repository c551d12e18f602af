"""Joint measurements of the true robot: white noise, dropouts, and the fault handling.

:class:`SensorModel` turns the plant's exact state (q, q̇) into what the controller measures:

    q_m = q + σ_q n_q,   q̇_m = q̇ + σ_q̇ n_q̇,   n_q, n_q̇ ~ N(0, I_7) independent per step,

and with probability ``dropout`` per step the measurement is lost: q_m and q̇_m are all NaN for
that step (one event drops both; a real FCI packet carries both). Determinism: three independent
streams are spawned from ``numpy.random.SeedSequence(seed)`` — [0] position noise, [1] velocity
noise, [2] dropout — and every stream whose parameter is non-zero is drawn once per step whether or
not the step is dropped. So the same (parameters, seed) give the same numbers, and turning dropout
on (or changing σ_q) leaves the realisation of the other streams unchanged. With all parameters 0
:meth:`SensorModel.measure` returns its inputs untouched and draws nothing.

:class:`HoldLastValid` is the fault handling the issue requires of every method: a measurement
with any non-finite entry never reaches the torque command; the last valid (q, q̇) is used for that
step instead and the step is counted in :attr:`HoldLastValid.sensor_faults`.

Loop use (as :func:`opvc_runtime.simulation.simulate.simulate` wires it; there a held step also keeps the
last valid step's feedback input, see that module)::

    sensor = SensorModel(q_noise_std, dq_noise_std, seed, dropout)
    guard = HoldLastValid(q0, dq0)          # the known start state is the first "valid" one
    ...
    q_m, dq_m = guard(*sensor.measure(plant.q, plant.dq))
    # controller, bounds and reference use q_m, dq_m; results get guard.sensor_faults

:data:`EXPERIMENT_LEVELS` are the realism levels of the ``cylinder_experiment`` and
``zigzag_experiment`` scenarios (their level set, :func:`opvc_codegen.scenario.level_set`).
"""

from __future__ import annotations

import math

import numpy as np

from opvc_codegen.errors import InputShapeError, ScenarioError
from opvc_codegen.scenario import level_set


def _std(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(f"{name} must be a number >= 0, got {value!r}")
    x = float(value)
    if not (math.isfinite(x) and x >= 0.0):
        raise ScenarioError(f"{name} must be a finite number >= 0 (a standard deviation), got {value!r}")
    return x


class SensorModel:
    """Noisy, lossy joint measurement; see the module docstring.

    Parameters
    ----------
    q_noise_std:
        σ_q (rad) of the white Gaussian noise on each measured joint position, >= 0.
    dq_noise_std:
        σ_q̇ (rad/s) on each measured joint velocity, >= 0.
    seed:
        Non-negative integer seed of the noise and dropout streams.
    dropout:
        Probability in [0, 1) that a step's measurement is lost (NaN q and q̇).
    n:
        Number of joints (the robot's); ``None``: the size of each measured q.
    """

    def __init__(self, q_noise_std: float = 0.0, dq_noise_std: float = 0.0, seed: int = 0,
                 dropout: float = 0.0, n: int | None = None) -> None:
        self.q_noise_std = _std("q_noise_std", q_noise_std)
        self.dq_noise_std = _std("dq_noise_std", dq_noise_std)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ScenarioError(f"sensors seed must be a non-negative integer, got {seed!r}")
        if isinstance(dropout, bool) or not isinstance(dropout, (int, float, np.integer, np.floating)):
            raise ScenarioError(f"dropout must be a probability in [0, 1), got {dropout!r}")
        if not (math.isfinite(float(dropout)) and 0.0 <= float(dropout) < 1.0):
            raise ScenarioError(
                f"dropout must be a probability in [0, 1) (1 would lose every measurement), got {dropout!r}"
            )
        self.seed = int(seed)
        self.dropout = float(dropout)
        self.n = None if n is None else int(n)
        self.active = bool(self.q_noise_std or self.dq_noise_std or self.dropout)
        self.reset()

    def reset(self) -> None:
        """Restart the three streams from ``seed`` (the same run twice gives the same numbers)."""
        sq, sdq, sdrop = np.random.SeedSequence(self.seed).spawn(3)
        self._rng_q = np.random.default_rng(sq)
        self._rng_dq = np.random.default_rng(sdq)
        self._rng_drop = np.random.default_rng(sdrop)
        self.steps = 0
        self.dropped = 0

    def measure(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """(q_m, q̇_m) for the true (q, q̇) of this step; all-NaN for a dropped step."""
        if not self.active:
            return q, dq
        self.steps += 1
        n = self.n if self.n is not None else len(q)
        q_m = q + self.q_noise_std * self._rng_q.standard_normal(n) if self.q_noise_std else np.array(q, float)
        dq_m = (dq + self.dq_noise_std * self._rng_dq.standard_normal(n)
                if self.dq_noise_std else np.array(dq, float))
        if self.dropout and self._rng_drop.random() < self.dropout:
            self.dropped += 1
            q_m = np.full(n, np.nan)
            dq_m = np.full(n, np.nan)
        return q_m, dq_m


class HoldLastValid:
    """Fault handling: a non-finite measurement is replaced by the last valid one and counted.

    ``q0``, ``dq0`` (the known start state) serve as the last valid measurement until the first
    real one arrives. :attr:`sensor_faults` counts the replaced steps; :attr:`fault` tells whether
    the last call replaced its input.
    """

    def __init__(self, q0, dq0=None, n: int | None = None) -> None:
        self.n = int(np.shape(q0)[0]) if n is None else int(n)  # default: the start state's size
        self._tiny = np.full(self.n, 2.0 ** -1000)
        self.reset(q0, dq0)

    def reset(self, q0, dq0=None) -> None:
        q0 = np.array(q0, dtype=float)
        dq0 = np.zeros(self.n) if dq0 is None else np.array(dq0, dtype=float)
        for name, v in (("q0", q0), ("dq0", dq0)):
            if v.shape != (self.n,):
                raise InputShapeError(f"{name} must have shape ({self.n},), got shape {v.shape}")
            if not np.all(np.isfinite(v)):
                raise InputShapeError(f"{name} must be finite (it is the first valid measurement), got {v}")
        self._q = q0
        self._dq = dq0
        self.sensor_faults = 0
        self.fault = False

    @property
    def last_q(self) -> np.ndarray:
        """The last valid measured q (the start state before the first)."""
        return self._q.copy()

    @property
    def last_dq(self) -> np.ndarray:
        return self._dq.copy()

    def __call__(self, q_m, dq_m) -> tuple[np.ndarray, np.ndarray]:
        """The measurement if every entry of q_m and q̇_m is finite, else the last valid one."""
        # one dot product per vector decides what isfinite(x).all() does (the 1 kHz loop's test):
        # weighted by 2^-1000, no finite x overflows (|x_i| 2^-1000 < 2e7), NaN gives NaN and
        # ±inf gives ±inf or NaN (no 0 · inf, so no invalid-value warning for a lone inf)
        try:
            ok = math.isfinite(np.dot(q_m, self._tiny) + np.dot(dq_m, self._tiny))
        except ValueError:  # (not of length n: the elementwise test)
            ok = bool(np.isfinite(q_m).all() and np.isfinite(dq_m).all())
        if ok:
            self._q = q_m
            self._dq = dq_m
            self.fault = False
            return q_m, dq_m
        self.sensor_faults += 1
        self.fault = True
        return self._q.copy(), self._dq.copy()


#: Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, "Dynamic identification of the Franka Emika
#: Panda robot with retrieval of feasible parameters using penalty-based optimization", IEEE RA-L
#: 2019: identified friction τ_f,i = φ1,i / (1 + exp(−φ2,i (q̇_i + φ3,i))) − φ1,i / (1 + exp(−φ2,i φ3,i)),
#: values as published by the authors (github.com/marcocognetti/FrankaEmikaPandaDynModel,
#: matlab/dyn_model_panda/get_FrictionTorque.m). φ1 in N m, φ2 in s/rad, φ3 in rad/s.
GAZ2019_FRICTION = {
    "phi1": (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489),
    "phi2": (5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336),
    "phi3": (0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526),
}

#: The realism levels of the ``*_experiment`` scenarios, {key: value} over their sections: the level
#: set ``experiment`` (opvc_codegen/scenarios/experiment_levels.toml, the basis of each beside it).
EXPERIMENT_LEVELS: dict[str, object] = {k: v for body in level_set("experiment").values() for k, v in body.items()}
