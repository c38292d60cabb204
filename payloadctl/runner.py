"""The onboard runner: load a controller file, keep the model state from measurements, and
return each tick's acceleration setpoint (or, for a shaper file, the shaped velocity
setpoint: `ShaperRunner`). Depends only on numpy and osqp.

    from payloadctl.runner import Runner
    runner = Runner.load("controller.json")          # refuses on any failure (DataError)
    an_sp, = runner.tick({"vn": 0.4, "swing_n": 0.02}, reference=[1.0])

Each tick: the estimator predicts the model state with the last command and corrects it with
the measured outputs (x = A x + B (u - u_bar); x += L (y - C x)), the reference generator (if
the file has one) ramps toward the reference, the QP's vectors are updated from (x, the
reference or its ramp over the horizon, previous command), OSQP solves warm-started, and the
first input plus u_bar is returned, clipped to the input and rate bounds.
"""

from __future__ import annotations

import numpy as np

from .control.condensed import design_of
from .control.limits import VehicleLimits
from .control.solver import MPCSolver
from .control.shaper import Shaper, ShapedSetpoint
from .errors import DataError
from .linear import VELOCITY_OF, LinearModel
from .store.controller import read_controller, validate
from .whitebox.swing_estimate import swing_observer

#: reference name -> the measured velocity it sets (vn_sp -> vn)
VELOCITY_OF_REFERENCE = {reference: velocity for velocity, reference in VELOCITY_OF.values()}


def _check_signals(limits: VehicleLimits, signals: dict, path: str | None) -> None:
    """`limits.check_signals`, its DataError naming the controller file `path`."""
    try:
        limits.check_signals(signals)
    except DataError as exc:
        raise DataError(exc.message, path) from None


class Runner:
    """A loaded, self-tested controller. Raises DataError from the constructor on any failure.

    Parameters
    ----------
    document : dict
        A sealed controller document (`read_controller`, or `to_controller` in memory).
    path : str, optional
        The file it came from, named in errors.
    self_test : bool
        Replay the document's self-tests (as the vehicle does on load).
    limits : VehicleLimits, optional
        The vehicle's limits (default: PX4's defaults, `VehicleLimits()`); the file's own bounds
        apply too, so the tighter of the two holds.
    """

    def __init__(self, document: dict, path: str | None = None, self_test: bool = True,
                 limits: VehicleLimits | None = None):
        try:
            validate(document)
        except DataError as exc:
            raise DataError(exc.message, path) from None
        self.document = document
        self.path = path
        self.limits = limits or VehicleLimits()
        self.ts = float(document["ts"])
        sig = document["signals"]
        self.outputs = [s["name"] for s in sig["outputs"]]
        self.inputs = [s["name"] for s in sig["inputs"]]
        self.references = [s["name"] for s in sig["references"]]
        self.scale = np.array([float(s.get("scale", 1.0)) for s in sig["outputs"]])
        design = design_of(document)
        #: the model the estimator runs (with the input-disturbance state when the file has one)
        self.model = LinearModel(design["A"], design["B"], design["C"], np.asarray(design["output_to_state"]),
                                 self.outputs, self.inputs, self.ts, np.asarray(document["u_bar"], dtype=float),
                                 document["model"]["layout"], document["model"].get("delays"),
                                 document["model"].get("states"))
        self.A, self.B, self.C, self.output_to_state = self.model.A, self.model.B, self.model.C, self.model.output_to_state
        self.gain = np.asarray(document["estimator"]["gain"], dtype=float)
        #: the estimator step x = (I - L C) (A x + B (u - u_bar)) + L y as one matrix on (x, u - u_bar, y)
        correct = np.eye(self.A.shape[0]) - self.gain @ self.C
        self._estimator = np.ascontiguousarray(np.hstack([correct @ self.A, correct @ self.B, self.gain]))
        self.u_bar = np.asarray(document["u_bar"], dtype=float)
        self.nu = len(self.inputs)
        self.velocity_outputs = list(document["roles"]["velocity_outputs"])
        #: the reference generator (two degrees of freedom): a ramp of this acceleration [m/s^2]
        #: from the present generator value toward the reference, previewed over the horizon
        self.reference_accel = (document.get("reference") or {}).get("acceleration_mps2")
        self.mpc = MPCSolver(design, document["solver"]["settings"], path)
        self.qp = self.mpc.qp
        #: the ramp's reach a k ts [m/s] at steps k = 1..N of the horizon (None: the reference held)
        self.reach = (None if self.reference_accel is None
                      else float(self.reference_accel) * self.ts * np.arange(1, self.qp.horizon + 1)[:, None])
        self.accel_min, self.accel_max, self.rate_step = self.mpc.accel_min, self.mpc.accel_max, self.mpc.rate_step
        self.swing = swing_observer(document, self.ts)  # None: the swing comes from a sensor
        self.reset()
        if self_test:
            self.mpc.self_test(document["self_tests"], float(document["solver"]["self_test_tolerance"]))

    #: what `command` returns: acceleration setpoints (a ShaperRunner's are velocity setpoints)
    setpoint = "acceleration"

    @classmethod
    def load(cls, path, trust_key=None, limits: VehicleLimits | None = None) -> "Runner | ShaperRunner":
        """The runner of a controller file: an MPC, or a ShaperRunner for a file of kind "shaper".

        Parameters
        ----------
        path : str or path-like
            The controller file.
        trust_key : str or path-like, optional
            A public key file from `payloadctl keygen`: the file must be signed by that key
            (needs the `cryptography` package).
        limits : VehicleLimits, optional
            The vehicle's limits on what the runner commands (default: `VehicleLimits()`).

        Returns
        -------
        Runner or ShaperRunner
        """
        document = read_controller(path, trust_key)
        if document.get("kind") == "shaper":
            return ShaperRunner(document, str(path), limits=limits)
        return cls(document, str(path), limits=limits)

    def reset(self) -> None:
        """Forget the measured history (the next tick initialises the state from its measurement)."""
        self.state = None
        if self.swing is not None:
            self.swing.reset()
        self.generator = None
        self.last_command = self.u_bar.copy()
        self.mpc.status, self.mpc.iterations = None, 0

    @property
    def solver(self):
        """The QP in OSQP (`MPCSolver.solver`)."""
        return self.mpc.solver

    @property
    def status(self) -> str | None:
        """OSQP's status of the last solve."""
        return self.mpc.status

    @property
    def iterations(self) -> int:
        """OSQP's iterations in the last solve."""
        return self.mpc.iterations

    def solve(self, state, reference, previous_input) -> np.ndarray:
        """First command of the MPC from a model state, references and the previous command.

        Parameters
        ----------
        state : array_like
            The model state (with the disturbance state, if the estimator has one).
        reference : array_like
            Velocity references [m/s], one per input, or their ramp over the horizon.
        previous_input : array_like
            The previous command [m/s^2] (the rate bound is relative to it).

        Returns
        -------
        numpy.ndarray
            The command [m/s^2], clipped to the input and rate bounds.
        """
        return self.mpc.solve(state, reference, previous_input)

    def update_state(self, measurement) -> np.ndarray:
        """Estimator step with the measured outputs.

        Parameters
        ----------
        measurement : dict or array_like
            The outputs by name, or in `outputs` order.

        Returns
        -------
        numpy.ndarray
            The state estimate.
        """
        if isinstance(measurement, dict):
            y = np.array([measurement[name] for name in self.outputs], dtype=float)
        else:
            y = np.asarray(measurement, dtype=float)
        if not np.isfinite(y).all():
            raise DataError(f"non-finite measurement {dict(zip(self.outputs, y.tolist()))}", self.path)
        y = y * self.scale
        if self.state is None:
            self.state = self.output_to_state @ y
        else:  # predict with the last command, correct with y (pred + L (y - C pred), folded)
            self.state = self._estimator @ np.concatenate((self.state, self.last_command - self.u_bar, y))
        return self.state

    def trajectory(self, reference) -> np.ndarray:
        """The reference the QP tracks this tick: the held reference, or with a reference
        generator the ramp r_k = g + clip(r - g, +-a k ts), k = 1..N, from its value g (the
        measured velocity on the first tick), which then advances one step.

        Parameters
        ----------
        reference : array_like
            The velocity references [m/s].

        Returns
        -------
        numpy.ndarray
            The reference, or its ramp (N, n_references).
        """
        r = np.asarray(reference, dtype=float)
        if self.reach is None:
            return r
        if self.generator is None:
            self.generator = (self.C @ self.state)[self.velocity_outputs]
        ramp = self.generator + np.minimum(np.maximum(r - self.generator, -self.reach), self.reach)
        self.generator = ramp[0]
        return ramp

    def tick(self, measurement, reference) -> np.ndarray:
        """One control period: plausibility of the measurement and reference (DataError:
        `VehicleLimits.check_signals`), estimator update, QP update, solve, and the command
        bounded by the vehicle's limits as well as the file's.

        Parameters
        ----------
        measurement : dict or array_like
            The measured outputs.
        reference : array_like
            The velocity references [m/s].

        Returns
        -------
        numpy.ndarray
            The commands [m/s^2].
        """
        y = measurement if isinstance(measurement, dict) else dict(zip(self.outputs, np.asarray(measurement, dtype=float)))
        _check_signals(self.limits, {**{name: y[name] for name in self.outputs},
                                     **dict(zip(self.references, np.ravel(reference)))}, self.path)
        return self._checked_tick(measurement, reference)

    def _checked_tick(self, measurement, reference) -> np.ndarray:
        """`tick` on signals already checked (`command` checks them all at once)."""
        x = self.update_state(measurement)
        u = self.solve(x, self.trajectory(reference), self.last_command)
        self.last_command = self.limits.bound_acceleration(u, self.last_command, self.ts)
        return self.last_command

    def command(self, signals: dict) -> dict:
        """One tick from named signals; the simulator hook and the MAVLink front end both call
        this. With swing_source "estimate", swing_n/swing_e come from vn, ve, vd and the
        attitude qw..qz instead.

        Parameters
        ----------
        signals : dict
            Outputs and references by name (e.g. vn, ve, swing_n, swing_e, vn_sp, ve_sp).

        Returns
        -------
        dict
            {input name: acceleration setpoint [m/s^2]}.
        """
        _check_signals(self.limits, signals, self.path)
        if self.swing is not None:
            estimated = self.swing.signals(signals)
            _check_signals(self.limits, estimated, self.path)
            signals = {**signals, **estimated}
        u = self._checked_tick(signals, [signals[name] for name in self.references])
        return dict(zip(self.inputs, u.tolist()))


class ShaperRunner:
    """A loaded, self-tested shaper file (kind "shaper"): the velocity-setpoint prefilter in
    front of the vehicle's own velocity loop. `command` has the MPC runner's interface and
    returns the shaped {vn_sp, ve_sp} [m/s], bounded by the vehicle's `limits` (speed, and its
    rate by the acceleration limit, from the measured velocity on the first tick). Raises
    DataError from the constructor on any failure."""

    setpoint = "velocity"

    def __init__(self, document: dict, path: str | None = None, self_test: bool = True,
                 limits: VehicleLimits | None = None):
        if document.get("kind") != "shaper":
            raise DataError("not a shaper file (kind is not 'shaper')", path)
        try:
            validate(document)
        except DataError as exc:
            raise DataError(exc.message, path) from None
        self.document, self.path, self.ts = document, path, float(document["ts"])
        self.limits = limits or VehicleLimits()
        self.references = [s["name"] for s in document["signals"]["references"]]
        sh = document["shaper"]
        self.shaper = Shaper(np.asarray(sh["times_s"], dtype=float), np.asarray(sh["amplitudes"], dtype=float))
        self.reset()
        if self_test:
            self._self_test()

    def reset(self) -> None:
        """Forget the past references (the next tick starts the shaper at rest at its reference)."""
        self.filters = [ShapedSetpoint(self.shaper, self.ts) for _ in self.references]
        self.last_setpoint = None

    def shaped(self, signals: dict) -> dict:
        """The shaper alone (what the self-tests check): {reference name: sum_i A_i r(t - t_i) [m/s]}."""
        return {name: f.step(float(signals[name])) for name, f in zip(self.references, self.filters)}

    def command(self, signals: dict) -> dict:
        """One tick: {reference name: shaped velocity setpoint [m/s]} from the named references,
        after the plausibility check of every signal (DataError: `VehicleLimits.check_signals`),
        bounded by the vehicle's limits."""
        _check_signals(self.limits, signals, self.path)
        shaped = self.shaped(signals)
        if self.last_setpoint is None:  # the rate bound starts from the measured velocity, where given
            self.last_setpoint = np.array([float(signals.get(VELOCITY_OF_REFERENCE[n], shaped[n])) for n in self.references])
        self.last_setpoint = self.limits.bound_velocity([shaped[n] for n in self.references], self.last_setpoint, self.ts)
        return dict(zip(self.references, self.last_setpoint.tolist()))

    def _self_test(self, tolerance: float = 1e-9) -> None:
        for i, case in enumerate(self.document["self_tests"]):
            self.reset()
            for k, (row, want) in enumerate(zip(case["references"], case["expected"])):
                got = self.shaped(dict(zip(self.references, row)))
                if not np.allclose([got[n] for n in self.references], want, rtol=0.0, atol=tolerance):
                    raise DataError(f"self-test {i} failed at tick {k}: shaped {list(got.values())} differs from "
                                    f"the expected {want}", self.path)
        self.reset()
