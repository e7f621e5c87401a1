"""What a simulation returns: the sensor streams, the ground truth on the solve grid, the run.

:class:`StreamRecord` is one simulated sensor's output, :class:`TwinTruth` the ground truth of
every solved state (what an estimate is scored against), :class:`SimResult` both together with
the scenario, the designs and the run's timing.  :meth:`SimResult.write` stores them as a
session file (:func:`write_session`): the design stored is the **nominal** one (what an
estimator uses); the twin's perturbed parameters, the scenario text and the failure count go
into the calibration metadata under ``"twin"``, with the rig conventions the streams follow.
Per-contact truth, tensions, ideal wrench and convergence flags go into an extra ``/twin`` group
(schema in ``docs/scenarios.md``), written after the rows so that the file keeps its prefix.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..design import RobotDesign
from ..errors import BayesProprioError, SessionError
from ..mechanics.chain import Contact
from ..models.sensors import SensorSpec
from ..samples import Stream, TruthSample
from .scenario import Scenario

if TYPE_CHECKING:
    from ..session import Attachment

__all__ = ["SimResult", "SimulationError", "StreamRecord", "TwinTruth", "twin_attachment", "write_session"]


class SimulationError(BayesProprioError, RuntimeError):
    """The twin could not produce a valid state (with ``on_failure="raise"``)."""


@dataclass
class StreamRecord:
    """What one simulated sensor reported.

    Attributes
    ----------
    stream : Stream
    t : ndarray, shape (m,)
        Reported time stamps [s] (with jitter).
    values : ndarray, shape (m, width)
        Readings in the units of :data:`~bayes_proprio.samples.STREAM_UNITS`.
    flags : ndarray of int64, shape (m,)
        :class:`~bayes_proprio.samples.SampleFlag` bits.
    seq : ndarray of int64, shape (m,)
        Index of each sample on the sensor's ideal sample grid (gaps = dropped samples).
    n_dropped : int
        Samples lost by the sensor model.
    spec : SensorSpec
        The sensor model used.
    """

    stream: Stream
    t: np.ndarray
    values: np.ndarray
    flags: np.ndarray
    seq: np.ndarray
    n_dropped: int
    spec: SensorSpec

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass
class TwinTruth:
    """Ground truth on the solve grid (``n`` states, ``K`` scenario contacts, ``P`` backbone points).

    The grid is ``k / solve_rate_hz`` plus the inputs' kinks (see :mod:`bayes_proprio.twin.simulate`),
    so ``t`` is increasing but not exactly uniform.

    Attributes
    ----------
    t : (n,)  time [s]
    contact_force : (n, 3)  resultant contact force [N], F/T **sensor** frame
    s_c : (n,)  arc length of the first active contact [mm] (NaN without contact)
    in_contact : (n,) bool  some contact carries force
    n_contacts : (n,) int  number of contacts carrying force
    tip_pose : (n, 7)  tip position [mm] and quaternion (w, x, y, z), base frame
    backbone : (n, P, 3)  backbone points [mm], base frame (at arc lengths ``backbone_s``)
    backbone_s : (P,)  unloaded arc length of each backbone point [mm]
    eta : (n, n_cab)  friction state of each cable
    contact_forces : (n, K, 3)  every contact's force [N], sensor frame (0 when inactive)
    contact_forces_base : (n, K, 3)  the same in the base frame (what the mechanics took)
    contact_s_c : (n, K)  every contact's arc length [mm] (NaN when inactive)
    contact_active : (n, K) bool  the contact was passed to the solve (carries force)
    contact_points : (n, K, 3)  contact points [mm], base frame (NaN when inactive)
    displacements : (n, n_cab)  commanded cable displacements [mm]
    tensions : (n, n_cab)  motor-side base tensions of the solve [N]
    wrench : (n, 6)  ideal wrench on the F/T sensor [N, N*mm], sensor frame
    q : (n, n_el, 3)  BCM unknowns of the twin's elements (for re-solving)
    converged : (n,) bool  the solve and the contact fixed point converged
    status : (n,) int  :class:`~bayes_proprio.mechanics.chain.SolveStatus` of the final solve
        (-1: the contact fixed point failed)
    solves : (n,) int  mechanics solves spent on the state
    contact_kinds, contact_names : list of str, length K
    contact_sides : (K,)  surface side of each contact
    """

    t: np.ndarray
    contact_force: np.ndarray
    s_c: np.ndarray
    in_contact: np.ndarray
    n_contacts: np.ndarray
    tip_pose: np.ndarray
    backbone: np.ndarray
    backbone_s: np.ndarray
    eta: np.ndarray
    contact_forces: np.ndarray
    contact_forces_base: np.ndarray
    contact_s_c: np.ndarray
    contact_active: np.ndarray
    contact_points: np.ndarray
    displacements: np.ndarray
    tensions: np.ndarray
    wrench: np.ndarray
    q: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    solves: np.ndarray
    contact_kinds: list[str] = field(default_factory=list)
    contact_names: list[str] = field(default_factory=list)
    contact_sides: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def contacts_at(self, i: int) -> list[Contact]:
        """The contacts the mechanics solved state ``i`` with (base frame), in scenario order."""
        return [
            Contact(self.contact_forces_base[i, k], float(self.contact_s_c[i, k]), float(self.contact_sides[k]))
            for k in np.flatnonzero(self.contact_active[i])
        ]

    def samples(self) -> Iterator[TruthSample]:
        """The truth as :class:`~bayes_proprio.samples.TruthSample` records."""
        for i in range(len(self)):
            yield TruthSample(
                t=float(self.t[i]),
                contact_force=self.contact_force[i],
                s_c=float(self.s_c[i]),
                in_contact=bool(self.in_contact[i]),
                tip_pose=self.tip_pose[i],
                backbone=self.backbone[i],
                eta=self.eta[i],
            )


@dataclass
class SimResult:
    """The output of :func:`simulate`.

    Attributes
    ----------
    scenario : Scenario
        The scenario as run (with the overrides applied).
    design : RobotDesign
        The nominal design (the estimator's).
    twin_design : RobotDesign
        The design the twin ran (perturbed, refined).
    streams : dict of Stream -> StreamRecord
        The sensor streams (``tip_pose`` only with a tracker).
    truth : TwinTruth
    n_failed : int
        States whose solve did not converge (their truth is NaN).
    timing : dict of str -> float
        Wall time [s] of the ``mechanics`` and ``sensors`` phases, ``n_states`` and ``n_solves``
        (mechanics solves, contact fixed points and retries included).
    """

    scenario: Scenario
    design: RobotDesign
    twin_design: RobotDesign
    streams: dict[Stream, StreamRecord]
    truth: TwinTruth
    n_failed: int
    timing: dict[str, float]

    @property
    def duration_s(self) -> float:
        return self.scenario.duration_s

    @property
    def dropped(self) -> dict[str, int]:
        """Samples lost per stream."""
        return {s.value: r.n_dropped for s, r in self.streams.items()}

    def rig_calibration(self) -> dict[str, Any]:
        """The rig conventions the recorded streams follow (:mod:`bayes_proprio.models.rig`):
        none, the BCM twin records the model's absolute quantities."""
        return {}

    def metadata(self) -> dict[str, Any]:
        """Everything about the twin an estimator must not silently miss (JSON-serialisable)."""
        sc = self.scenario
        td = self.twin_design
        failed_t = self.truth.t[~self.truth.converged]
        return {
            "scenario": sc.name,
            "scenario_source": sc.source,
            "scenario_toml": sc.toml_text,
            "duration_s": sc.duration_s,
            "seed": sc.seed,
            "solve_rate_hz": sc.solve_rate_hz,
            "robot": sc.robot,
            "truth_design_factors": dict(sc.truth_factors),
            "elements_per_flexure": sc.elements_per_flexure,
            "twin_design": {
                "name": td.name,
                "E_A": td.material.E_A,
                "E_M": td.material.E_M,
                "elements_per_flexure": sc.elements_per_flexure,
                "cables": [
                    {
                        "name": c.name,
                        "offset": c.offset,
                        "friction": c.friction,
                        "guide_friction": c.guide_friction,
                        "modulus": c.modulus,
                    }
                    for c in td.cables
                ],
            },
            "friction": {"slip_length_mm": sc.slip_length_mm, "initial_eta": sc.initial_eta.tolist()},
            "contacts": [c.describe() for c in sc.contacts],
            "n_failed_solves": int(self.n_failed),
            "failed_times_s": failed_t[:1000].tolist(),
            "dropped": self.dropped,
            "backbone_s_mm": self.truth.backbone_s.tolist(),
            "truth_frames": {"contact_force": "F/T sensor frame", "tip_pose": "base frame", "backbone": "base frame"},
            "twin_group": "/twin holds every contact's force, s_c and point, tensions, ideal wrench, convergence",
        }

    def write(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write the session file: streams, ground truth and the twin's metadata
        (:func:`write_session`, whose parameters, return value and errors these are)."""
        return write_session(self, path, overwrite=overwrite)


#: The :class:`TwinTruth` arrays stored in the ``/twin`` group.
TWIN_ARRAYS = (
    "t",
    "contact_forces",
    "contact_forces_base",
    "contact_s_c",
    "contact_active",
    "contact_points",
    "n_contacts",
    "tensions",
    "displacements",
    "wrench",
    "converged",
    "status",
    "solves",
    "contact_sides",
    "backbone_s",
)


def write_session(result: SimResult, path: str | Path, overwrite: bool = False) -> Path:
    """Write ``result`` as a session file: streams, ground truth and the twin's metadata.

    Parameters
    ----------
    result : SimResult
        The simulation to store.
    path : str or Path
        File to create.
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path

    Raises
    ------
    SessionError
        The session package is missing, the nominal design has no TOML text, or the file cannot
        be written.
    """
    try:
        from ..session import SessionWriter
    except ImportError as exc:  # pragma: no cover - the session package ships alongside
        raise SessionError(f"cannot write {path}: bayes_proprio.session is not available ({exc})") from exc
    p = Path(path)
    design = result.design
    if not design.toml_text:
        raise SessionError(f"{p}: the nominal design {design.name!r} has no TOML text to store")
    tr = result.truth
    stream_meta: dict[str, dict[str, Any]] = {}
    for s, r in result.streams.items():
        sp = r.spec
        stream_meta[s.value] = {
            "sensor": f"simulated {sp.name}",
            "rate_hz": sp.rate_hz,
            "noise_std": np.asarray(sp.noise_std).tolist(),
            "bias": np.asarray(sp.bias).tolist(),
            "resolution": np.asarray(sp.resolution).tolist(),
            "range": [x if math.isfinite(x) else "inf" for x in np.atleast_1d(sp.range).tolist()],
            "jitter_std_s": sp.jitter_std_s,
            "drop_prob": sp.drop_prob,
            "dropped": r.n_dropped,
            "seq": "index on the sensor's ideal sample grid",
        }
    with SessionWriter(
        p,
        design.n_cables,
        design.toml_text,
        design.name,
        calibration={"twin": result.metadata(), **result.rig_calibration()},
        stream_meta=stream_meta,
        truth_points=int(tr.backbone.shape[1]),
        overwrite=overwrite,
        attachments={"twin": twin_attachment(tr)},
    ) as w:
        for s, r in result.streams.items():
            w.append_block(s, r.t, r.values, r.flags, r.seq)
        w.append_truth_block(tr.t, tr.contact_force, tr.s_c, tr.in_contact, tr.tip_pose, tr.backbone, tr.eta)
    return p


def twin_attachment(truth: TwinTruth) -> Attachment:
    """The ``/twin`` group of a session: every contact's truth, tensions, ideal wrench, convergence.

    Parameters
    ----------
    truth : TwinTruth

    Returns
    -------
    Attachment
        The arrays :data:`TWIN_ARRAYS` and their units (``units_json``), the contacts' kinds and
        names (``contact_kinds_json``, ``contact_names_json``).
    """
    from ..session import Attachment

    attrs = {
        "contact_kinds_json": json.dumps(truth.contact_kinds),
        "contact_names_json": json.dumps(truth.contact_names),
        "units_json": json.dumps(
            {
                "t": "s",
                "contact_forces": "N (sensor frame)",
                "contact_forces_base": "N (base frame)",
                "contact_s_c": "mm",
                "contact_points": "mm (base frame)",
                "tensions": "N",
                "displacements": "mm",
                "wrench": "N,N,N,N*mm,N*mm,N*mm (sensor frame)",
                "eta": "1",
            }
        ),
    }
    return Attachment(attrs=attrs, arrays={name: np.asarray(getattr(truth, name)) for name in TWIN_ARRAYS})
