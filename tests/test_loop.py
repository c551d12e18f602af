"""The one closed loop (runtime/simulation/loop.py) on the compiled step: its two plant steps agree,
a plant that diverges ends the run with a message, the same run twice gives the same numbers.
Real pieces throughout (IK, TOPP, DART, the generated C)."""

from __future__ import annotations

import dataclasses

import numpy as np

from opvc_codegen import step as sc
from opvc_codegen.scenario import apply_overrides
from opvc_runtime.simulation import loop
from opvc_runtime.simulation.backends import CompiledBackend
from opvc_runtime.simulation.simulate import make_plant, simulate, start_run
import contract


def _close(a, b):
    """Two clocks agree under the contract (tests/contract.py)."""
    return contract.close_scaled(float(a), float(b), 1.0)


class _General:
    """A plant that says it is not ideal: the loop steps it through RobotPlant.step (World.step
    under the unclipped command) instead of step_ideal."""

    ideal = False

    def __init__(self, plant):
        self._plant = plant

    def __getattr__(self, name):
        return getattr(self._plant, name)


def _started(off, method, plant):
    """The compiled step of ``method`` on ``plant``, both at rest at the start of the path."""
    plant, law, gen, cs = start_run(off, method, plant=plant, reference=False)
    backend = CompiledBackend(cs, law, off.robot)
    backend.start(plant.q, plant.dq, measured=False)
    return backend


def test_ideal_step_agrees_with_plant_step(cylinder_offline):
    """The ideal plant's step (setForces / forward dynamics / integration / getPositions /
    getVelocities with the C step's clipped torque, without World.step's constraint solver)
    against RobotPlant.step (World.step under the unclipped command) for the same compiled step
    through the loop's one segment runner: traces, final state, clock, saturation and step counts."""
    off = cylinder_offline
    runs = []
    for plant in (make_plant(off), _General(make_plant(off))):
        seg = loop.run_segment(_started(off, "opvc", plant), plant, None, 1500)
        assert seg.diverged is None and seg.event == 0
        runs.append((seg.trace[:seg.n], plant.q, plant.saturated_steps, plant.steps, plant.time))
    (ta, qa, sa, na, tma), (tb, qb, sb, nb, tmb) = runs
    assert ta.shape == tb.shape == (1500, sc.NOUT)
    for k in ("q", "tau", "tau_applied", "s", "sd", "gamma"):
        o, m = sc.OUT[k]
        x, y = ta[:, o:o + m], tb[:, o:o + m]
        contract.assert_close_scaled(x, y, contract.vector_scale(x, y), what=k)
    contract.assert_close_scaled(qa, qb, 1.0, what="q_final")
    assert (sa, na) == (sb, nb) == (0, 1500) and _close(tma, tmb)


def test_loop_reports_a_plant_that_diverges(cylinder_offline):
    """A plant whose DART state is made infinite behind its back: with either plant step the
    segment ends after its first plant step (RobotPlant.step's divergence error; the ideal step:
    the compiled step's non-finite-state event on the next step), with a message, no traceback."""
    off = cylinder_offline
    for general in (False, True):
        plant = make_plant(off)
        plant = _General(plant) if general else plant
        backend = _started(off, "pvc", plant)
        plant.skeleton.setVelocities(np.full(7, np.inf))
        seg = loop.run_segment(backend, plant, None, 50)
        assert seg.diverged is not None, general
        assert seg.n == 1, (general, seg.n)  # the plant's step that diverged, then no other


def test_compiled_runs_are_deterministic(cylinder_offline):
    """The same compiled run twice (fresh plants, the same seeded sensor streams: noise and
    dropout through the general path): identical numbers, bit for bit (same code, same seed)."""
    off = dataclasses.replace(cylinder_offline, scenario=apply_overrides(
        cylinder_offline.scenario, {"sensors.q_noise_std": 1e-5, "sensors.dq_noise_std": 1e-3,
                                    "sensors.dropout": 0.01}))
    a, b = (simulate(off, "opvc", t_max=0.4, engine="c") for _ in range(2))
    for k in ("s", "sd", "tau_cmd", "tau_applied", "q", "gamma", "tip_error"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    assert a.sensor_faults == b.sensor_faults > 0 and a.status == b.status
