"""What the optimisation problems need to know about a model: a pure JAX function of the paper's 8
inputs, the outputs it returns, the box it can be trusted in, and the aircraft it describes."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import jax
import numpy as np

from vtol_aero.aircraft import Aircraft, load_aircraft
from vtol_aero.data import ModelFileError
from vtol_aero.exported import digest
from vtol_aero.model import LowFidelityModel, require_float64
from vtol_aero.paper import OUTPUTS, PAPER_INPUTS, paper_function

from .bridge import ParamBox, jax_function

__all__ = ["TrimModel", "LOWFI_BOX", "LOWFI_MODELS"]

# where the low-fidelity model may be used: the paper's box, any tilt-rotor RPM up to 10000, hover
# rotors from stopped to 6000 RPM
LOWFI_BOX = {"speed": (0.0, 45.0), "alpha_deg": (-15.0, 15.0), "rpm_star": (0.0, 10000.0),
             "rpm_port": (0.0, 10000.0), "tilt_star_deg": (0.0, 110.0),
             "tilt_port_deg": (0.0, 110.0), "elevator_deg": (-15.0, 15.0),
             "rpm_hover": (0.0, 6000.0)}


class _EnsembleMean:
    """The mean of several surrogates' outputs: a pure JAX function of the 8 inputs."""

    def __init__(self, members):
        self.members = members

    def __call__(self, x):
        return sum(m(x) for m in self.members) / len(self.members)


# the names of the physics itself (what TrimModel.lowfi names its models): the paper's
# low-fidelity model, and the same with the rotors' in-plane force (docs/blown_wing.md)
LOWFI_MODELS = ("lowfi", "lowfi+inplane")


@dataclass(eq=False)
class TrimModel:
    """``fun(x (8,)) -> y`` with ``y`` in ``outputs`` order (coefficients on q_ref, power in W)."""

    name: str
    fun: object
    outputs: tuple[str, ...]
    box: dict[str, tuple[float, float]]
    aircraft: Aircraft
    cache: dict = field(default_factory=dict, repr=False)  # compiled solvers, one per problem
    # how a worker process rebuilds this model: ("lowfi", Aircraft) or ("folder", path, aircraft)
    origin: tuple | None = field(default=None, repr=False)
    # an ensemble's spread: f(x (m, 8)) -> (m, k) standard deviation of the members (else None)
    spread: object = field(default=None, repr=False)
    # names everything the model's function closes over (its files, its aircraft), so its traced
    # programs can be kept between runs (vtol_aero.exported); None: a model built in this process
    trace_key: str | None = field(default=None, repr=False)

    def __post_init__(self):
        missing = [o for o in ("CL", "CD", "Cm", "power") if o not in self.outputs]
        if missing:
            raise ValueError(f"TrimModel {self.name}: outputs {list(self.outputs)} lack "
                             f"{missing}; trim needs CL, CD, Cm and power. Fix: train the "
                             "surrogate with those outputs.")
        require_float64(f"TrimModel {self.name}")
        fun = self.fun
        # a model that splits into f(x, p) (a refined model: p its discrepancy's arrays) is
        # compiled with p as an argument, so update() can swap p in without a new compile
        # pfun(x, p): the function the bridge compiles (p: the arrays update() may swap)
        if hasattr(fun, "split"):
            self.pfun, p = fun.split()
            self.params = ParamBox(p)
        elif hasattr(fun, "learned_split"):  # a surrogate: its weights are arguments too, so
            # every training seed of one architecture runs the same compiled programs
            self.pfun, p = fun.learned_split()
            self.params = ParamBox(p)
        else:
            self.pfun, self.params = (lambda x, _p: fun(x)), ParamBox(())
        # points (k, 8) -> outputs (k, m); the bridge reuses it (one compile serves both)
        self._batched = jax.jit(jax.vmap(self.pfun, in_axes=(0, None)))
        # a speculating one-point bridge's kernels (see outputs_at), once one is built
        self._kernels = None

    def outputs_at(self, x) -> dict[str, float]:
        """Outputs at one input vector (8,) in the paper's order, evaluated by JAX outside any
        optimiser, as {output name: value}. (``LowFidelityModel.evaluate`` is the physics'
        keyword interface; this is the flat one the optimisers use.)"""
        require_float64(f"TrimModel {self.name}")
        x = np.asarray(x, dtype=float)[None]
        if self._kernels is not None:
            # the trim NLP's compiled value-and-Jacobian program gives the value too: a second
            # program compiled for the value alone would cost as much time as the trims
            y = np.asarray(self._kernels.jac(x, self.params.value)[1])[0]
        else:
            y = np.asarray(self._batched(x, self.params.value))[0]
        return dict(zip(self.outputs, map(float, y)))

    def casadi(self, name: str, batch: int | None = None, speculate: bool = False):
        """This model as a CasADi function through the bridge (``batch``: N points stacked;
        ``speculate``: see :func:`trim.bridge.jax_function`)."""
        f = jax_function(self.pfun, 8, batch=batch, name=name, params=self.params,
                         speculate=speculate, value_kernel=self._batched,
                         persist=self.trace_key, n_out=len(self.outputs))
        if batch is None and speculate and self._kernels is None:
            self._kernels = f.k
        return f

    def update(self, fun) -> bool:
        """Make this model ``fun``, keeping everything compiled from it (the solvers in
        :attr:`cache` included), when ``fun`` differs from the current function only in the
        arrays that :meth:`casadi` passes as arguments: the same base model, arrays of the same
        shapes (a refined model with its discrepancy padded, see
        ``vtol_aero.discrepancy.Discrepancy.padded``). Returns False, changing nothing,
        otherwise: then build a new TrimModel."""
        if not (hasattr(fun, "split") and hasattr(self.fun, "split")
                and getattr(fun, "base", None) is getattr(self.fun, "base", None)):
            return False
        _, p = fun.split()
        old = self.params.value
        same = jax.tree.structure(p) == jax.tree.structure(old) and all(
            np.shape(a) == np.shape(b) and np.result_type(a) == np.result_type(b)
            for a, b in zip(jax.tree.leaves(p), jax.tree.leaves(old), strict=True))
        if not same:
            return False
        self.fun = fun
        self.params.value = p
        return True

    @property
    def lo(self) -> np.ndarray:
        return np.array([self.box[k][0] for k in PAPER_INPUTS])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.box[k][1] for k in PAPER_INPUTS])

    @staticmethod
    def named(name: str, aircraft="default") -> TrimModel:
        """The physics by the name a command line gives it (one of :data:`LOWFI_MODELS`)."""
        if name not in LOWFI_MODELS:
            raise ValueError(f"model {name!r}: expected one of {list(LOWFI_MODELS)}.")
        return TrimModel.lowfi(aircraft, inplane_force=name == "lowfi+inplane")

    @staticmethod
    def lowfi(aircraft="default", inplane_force: bool = False) -> TrimModel:
        """The low-fidelity physics itself (``inplane_force``: with the rotors' in-plane force,
        see :class:`vtol_aero.model.LowFidelityModel`)."""
        m = LowFidelityModel(aircraft, inplane_force=inplane_force)
        return TrimModel("lowfi+inplane" if inplane_force else "lowfi", paper_function(m),
                         OUTPUTS, dict(LOWFI_BOX), m.aircraft,
                         origin=("lowfi", m.aircraft, bool(inplane_force)),
                         trace_key=f"lowfi {bool(inplane_force)}\n{digest(m.aircraft)}")

    @staticmethod
    def from_surrogate(sur, box: dict, aircraft=None, name: str | None = None) -> TrimModel:
        """A trained surrogate, trusted in ``box`` (its training data's ranges)."""
        phys = sur.physics()
        ac = aircraft or (phys.aircraft if phys is not None else load_aircraft("default"))
        model = TrimModel(name or sur.kind, sur, tuple(sur.output_names), dict(box), ac)
        if hasattr(sur, "predictive_std"):  # a Gaussian process: its posterior spread
            model.spread = jax.jit(jax.vmap(sur.predictive_std))
        return model

    @staticmethod
    def load(folder, aircraft=None) -> TrimModel:
        """A model folder written by ``vtol-aero train``: the trusted box is its training rows'
        range, recorded in model.json. An ensemble's folder gives the members' mean, and
        :attr:`spread` their standard deviation."""
        from vtol_aero.discrepancy import Refined, is_refined, load_refined
        from vtol_aero.training import Ensemble, load_any, load_meta

        folder = Path(folder)
        if is_refined(folder):  # written by 'vtol-aero refine': a base model + a discrepancy
            meta, disc = load_refined(folder)
            base = TrimModel.load(folder / "base", aircraft)
            if list(base.outputs) != list(meta["outputs"]):
                raise ModelFileError(f"{folder}: refined.json's outputs {meta['outputs']} are not "
                                     f"the base model's {list(base.outputs)}. Fix: rerun "
                                     "'vtol-aero refine'.")
            model = TrimModel(folder.name, Refined(base.fun, disc, base.outputs), base.outputs,
                              base.box, base.aircraft)
            model.spread = base.spread
            model.origin = ("folder", str(folder), model.aircraft)
            return model
        files = _model_digests(folder)  # before and after: a folder rewritten meanwhile gets none
        sur = load_any(folder, aircraft)
        members = sur.members if isinstance(sur, Ensemble) else [sur]
        first = folder / "member-0" if isinstance(sur, Ensemble) else folder
        meta, _ = load_meta(first)  # checked against its recorded hash
        box = meta.get("trusted_box")
        if not box:
            raise ModelFileError(f"{folder}: model.json has no trusted_box (the training data's "
                                 "input ranges). Fix: retrain with 'vtol-aero train', which "
                                 "records it.")
        try:
            box = {k: (float(box[k][0]), float(box[k][1])) for k in PAPER_INPUTS}
            if not all(np.isfinite(v).all() and v[0] <= v[1] for v in box.values()):
                raise ValueError
        except (KeyError, TypeError, ValueError, IndexError):
            raise ModelFileError(f"{folder}: model.json's trusted_box is malformed (expected "
                                 f"[lo, hi] for each of {list(PAPER_INPUTS)}). Fix: "
                                 "retrain.") from None
        ac = aircraft if isinstance(aircraft, Aircraft) else (
            load_aircraft(aircraft) if aircraft else None)
        model = TrimModel.from_surrogate(members[0], box, ac, name=folder.name)
        if len(members) > 1:
            model = TrimModel(folder.name, _EnsembleMean(tuple(members)), model.outputs, box,
                              model.aircraft)
            model.spread = sur.spread
        model.origin = ("folder", str(folder), model.aircraft)
        if files and files == _model_digests(folder):
            model.trace_key = f"folder\n{files}\n{digest(model.aircraft)}"
        return model

    def portable(self, scratch) -> tuple:
        """A picklable recipe that rebuilds this model in another process (see :func:`rebuild`).
        A surrogate that was never saved is written to the folder ``scratch`` first."""
        if self.origin is not None:
            return self.origin
        if not hasattr(self.fun, "config"):
            raise ValueError(f"model {self.name!r} wraps a plain function, which worker "
                             "processes cannot rebuild. Fix: use workers=1, or save the "
                             "surrogate with vtol_aero.training.save_model and TrimModel.load it.")
        from vtol_aero.training import save_model

        folder = Path(scratch) / "model"
        save_model(self.fun, folder, extra={"trusted_box": {k: list(v) for k, v in
                                                            self.box.items()}},
                   aircraft=self.aircraft, overwrite=True)
        return ("folder", str(folder), self.aircraft)

    @staticmethod
    def rebuild(origin: tuple) -> TrimModel:
        """The model that :meth:`portable` describes."""
        if origin[0] == "lowfi":
            return TrimModel.lowfi(origin[1], *origin[2:])
        return TrimModel.load(origin[1], origin[2])


def _model_digests(folder: Path) -> str:
    """The recorded sha256 of every model.json in a model folder (an ensemble's members), which
    covers its weights (``vtol_aero.training``); empty where one cannot be read."""
    try:
        found = sorted(folder.rglob("model.json"))
        return " ".join(f"{q.relative_to(folder)}:{json.loads(q.read_text())['sha256']}"
                        for q in found)
    except (OSError, ValueError, KeyError, TypeError):
        return ""
