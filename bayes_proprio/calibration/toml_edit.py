"""The calibrated design as TOML: the base design's TOML with the calibrated keys replaced.

:func:`calibrated_toml` parses the base design's ``toml_text``, sets

* ``material.E_A``, ``material.E_M`` (times ``k_E``) and ``[material.austenite]`` (a ``table``
  with ``bend``/``xi`` lists) when they were identified;
* per cable ``friction`` (and ``guide_friction``, ``site_friction`` scaled alike), ``offset``,
  ``compliance`` (``[[T, c], ...]``) and ``presliding`` (``x_ps`` [mm]) when identified;
* the material and cable keys that were not identified from the design *object* (so that a design
  changed in memory, e.g. by :meth:`~bayes_proprio.design.RobotDesign.scaled`, is written as it
  is; its joints must still match its text, which is checked);
* ``name``, ``description`` and ``notes`` (what was calibrated, from which sessions, and what the
  data could not identify),

and writes it back with :func:`dumps` (comments of the base file are not kept; everything else
is).  The text is checked by :func:`bayes_proprio.design.loads_design` before it is returned.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from typing import Any

import numpy as np

from ..design import RobotDesign, loads_design
from ..errors import DesignError
from ..materials import AusteniteLaw, ConstantAustenite
from .params import Params

__all__ = ["calibrated_toml", "dumps"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise DesignError(f"cannot write the non-finite number {f!r} into a design")
        return repr(f)
    if isinstance(v, str):
        if "\n" in v and not any(ord(ch) < 32 and ch not in "\n\t" for ch in v):
            # a multi-line basic string keeps long notes readable
            return '"""\n' + v.replace("\\", "\\\\").replace('"""', '""\\"') + '"""'
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, np.ndarray):
        return _value(v.tolist())
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise DesignError(f"cannot write a value of type {type(v).__name__} into a design")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _emit(d: dict[str, Any], prefix: str, lines: list[str]) -> None:
    for k, v in d.items():
        if not isinstance(v, dict) and not _is_table_array(v):
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in d.items():
        name = f"{prefix}.{_key(k)}" if prefix else _key(k)
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{name}]")
            _emit(v, name, lines)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _emit(item, name, lines)


def dumps(data: dict[str, Any], header: str = "") -> str:
    """TOML text of a parsed design (nested tables and arrays of tables; no dates)."""
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    _emit(data, "", lines)
    return "\n".join(lines).strip("\n") + "\n"


def calibrated_toml(base: RobotDesign, p: Params, identified: dict[str, bool], summary: str, header: str = "") -> str:
    """The base design's TOML with the identified quantities of ``p``.

    Parameters
    ----------
    base : RobotDesign
        Must carry its ``toml_text`` (designs loaded from TOML do).
    p : Params
        Calibrated values.
    identified : dict of str -> bool
        Which to write: ``"stiffness"``, ``"xi"``, ``"mu:<a>"``, ``"offset:<a>"``,
        ``"compliance:<a>"``, ``"presliding:<a>"`` (``a`` the cable index).
    summary : str
        Appended to the design's ``notes``.
    header : str
        Comment lines at the top of the file.

    Returns
    -------
    str
        TOML that :func:`~bayes_proprio.design.loads_design` accepts.
    """
    if not base.toml_text:
        raise DesignError(f"the base design {base.name!r} has no TOML text; load it from a TOML file or a preset")
    data = tomllib.loads(base.toml_text)
    # material and cables are written from the design object (a design perturbed in memory, e.g.
    # by RobotDesign.scaled, keeps its parent's text); the rest of the text is kept as it is
    mat = data.setdefault("material", {})
    k = p.stiffness if identified.get("stiffness") else 1.0
    mat["E_A"] = float(base.material.E_A) * k
    mat["E_M"] = float(base.material.E_M) * k
    if identified.get("xi") and p.xi is not None:
        mat["austenite"] = {
            "kind": "table",
            "bend": [float(x) for x in p.xi[:, 0]],
            "xi": [float(min(max(x, 0.0), 1.0)) for x in p.xi[:, 1]],
        }
    else:
        mat["austenite"] = _law(base.material.austenite)
    cables = data.get("cables", [])
    if len(cables) != base.n_cables:
        raise DesignError(
            f"the base design {base.name!r} has {base.n_cables} cables but its TOML text has "
            f"{len(cables)}; save the design to TOML before calibrating it"
        )
    for a, ct in enumerate(cables):
        c = base.cables[a]
        mu = float(p.mu[a]) if identified.get(f"mu:{a}") else c.friction
        r = mu / c.friction if c.friction > 0 else None
        ct["friction"] = mu
        ct["guide_friction"] = float(c.guide_friction * r) if r is not None else float(c.guide_friction)
        if c.site_friction:
            ct["site_friction"] = {
                str(kk): float(v * r) if r is not None else float(v) for kk, v in c.site_friction.items()
            }
        ct["offset"] = float(p.offsets[a]) if identified.get(f"offset:{a}") else float(c.offset)
        ct["modulus"] = float(c.modulus)
        if identified.get(f"presliding:{a}") and p.presliding is not None:
            ct["presliding"] = float(p.presliding[a])
        table = p.compliance[a]
        if identified.get(f"compliance:{a}") and table is not None:
            ct["compliance"] = [[float(t), float(x)] for t, x in table]
        elif c.compliance.shape[0]:
            ct["compliance"] = c.compliance.tolist()
        else:
            ct.pop("compliance", None)
    data["name"] = f"{base.name}_calibrated" if not base.name.endswith("_calibrated") else base.name
    desc = str(data.get("description", base.description))
    data["description"] = (desc + " " if desc else "") + "Calibrated from recorded sessions (bayes-proprio calibrate)."
    notes = str(data.get("notes", "")).rstrip()
    data["notes"] = (notes + "\n\n" if notes else "") + summary.strip() + "\n"
    # keep the key order of the schema: scalars first
    text = dumps(data, header)
    out = loads_design(text, "<calibrated design>")  # raises DesignError if anything is off
    same = len(out.joints) == len(base.joints) and all(
        (j.channel_length, j.beam_length, j.elements, j.section.I, j.section.A)
        == (b.channel_length, b.beam_length, b.elements, b.section.I, b.section.A)
        for j, b in zip(out.joints, base.joints)
    )
    if not same:
        raise DesignError(
            f"the TOML text of the base design {base.name!r} does not describe its joints (was it "
            f"changed in memory, e.g. by with_elements?); save the design to TOML before calibrating it"
        )
    return text


def _law(law: AusteniteLaw) -> dict[str, Any]:
    """TOML table of an austenite law."""
    tab = np.asarray(law.table(), float)
    if isinstance(law, ConstantAustenite):
        return {"kind": "constant", "value": float(law.value)}
    return {"kind": "table", "bend": [float(x) for x in tab[:, 0]], "xi": [float(x) for x in tab[:, 1]]}
