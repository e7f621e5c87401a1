"""The analysis notebooks (notebooks/*.py, jupytext percent format) run headless and their key
numbers hold.

Each notebook is converted with jupytext, executed with nbclient on the ``python3`` kernel of
this interpreter (ipykernel; registered in a temporary folder if the environment has none),
with a timeout per cell, and ends by printing a JSON dict of its key numbers, which the tests
read from the executed notebook's last output and check; its figures must be in the outputs.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import pytest

nbclient = pytest.importorskip("nbclient")
jupytext = pytest.importorskip("jupytext")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
CELL_TIMEOUT_S = 240  # generous: the machine may be shared; the notebooks take ~10-25 s each


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """A ``python3`` kernel spec for this interpreter, and the environment the kernels inherit."""
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    mp = pytest.MonkeyPatch()
    mp.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend puts the figures into the outputs
    try:
        spec = KernelSpecManager().get_kernel_spec("python3")
        usable = (
            spec.argv[0] in ("python", "python3", sys.executable)
            or Path(spec.argv[0]).resolve() == Path(sys.executable).resolve()
        )
    except NoSuchKernel:
        usable = False
    if not usable:  # register this interpreter's ipykernel in a temporary data folder
        from ipykernel.kernelspec import install

        prefix = tmp_path_factory.mktemp("jupyter")
        install(kernel_name="python3", prefix=str(prefix))
        mp.setenv("JUPYTER_PATH", str(prefix / "share" / "jupyter") + os.pathsep + os.environ.get("JUPYTER_PATH", ""))
    yield
    mp.undo()


def run_notebook(name: str, prelude: str | None = None) -> dict:
    """Execute ``notebooks/<name>.py`` (after a ``prelude`` code cell, if given) and return the
    JSON dict its last cell prints."""
    path = NOTEBOOKS / f"{name}.py"
    nb = jupytext.read(path)
    if prelude:
        import nbformat

        nb.cells.insert(0, nbformat.v4.new_code_cell(prelude))
    client = nbclient.NotebookClient(
        nb, timeout=CELL_TIMEOUT_S, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOKS)}}
    )
    client.execute()
    last = [c for c in nb.cells if c.cell_type == "code"][-1]
    text = "".join(
        o.get("text", "") for o in last.outputs if o.get("output_type") == "stream" and o.get("name") == "stdout"
    )
    assert text.strip(), f"{name}: the last cell printed nothing"
    out = json.loads(text)
    out["_figures"] = sum(
        "image/png" in o.get("data", {})
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
        if o.get("output_type") == "display_data"
    )
    return out


def finite(*values) -> bool:
    out = []
    for v in values:
        if isinstance(v, dict):
            out.append(finite(*v.values()))
        elif isinstance(v, (list, tuple)):
            out.append(finite(*v))
        else:
            out.append(isinstance(v, (int, float)) and math.isfinite(v))
    return all(out)


def test_notebooks_are_percent_scripts():
    names = sorted(p.stem for p in NOTEBOOKS.glob("*.py"))
    assert names == [
        "a_filter_vs_smoother",
        "b_consistency",
        "c_sensitivity",
        "d_reset_passive_active",
        "e_multiple_contacts",
        "f_crlb",
        "g_two_contacts",
    ]
    for n in names:
        nb = jupytext.read(NOTEBOOKS / f"{n}.py")
        assert sum(c.cell_type == "code" for c in nb.cells) >= 3, n
        assert nb.cells[0].cell_type == "markdown", n


@pytest.mark.slow
def test_a_filter_vs_smoother(kernel_env):
    r = run_notebook("a_filter_vs_smoother")
    if r["skipped"]:
        pytest.skip(f"notebook (a): {r['skipped']}")
    assert r["_figures"] >= 1
    ex = r["experiments"]
    assert set(ex) == {"tip_load", "active_contact", "passive_contact"}
    for name, per in ex.items():
        ukf, sm = per["ukf"], per["smoother"]
        assert finite(ukf, sm), (name, per)
        assert sm["force_err_g"] <= ukf["force_err_g"], (name, sm["force_err_g"], ukf["force_err_g"])
        assert sm["force_bound95_g"] > 0 and ukf["force_bound95_g"] > 0
        if name == "tip_load":  # at the tip both sit on the bound s_c = L
            assert sm["s_c_err_mm"] < 0.05 and ukf["s_c_err_mm"] < 0.05, per
        else:  # no worse, to 5 %: on the obstacle the contact slides, which neither's random walk
            # models, and there the two agree to a few percent
            assert sm["s_c_err_mm"] <= 1.05 * ukf["s_c_err_mm"], (name, sm["s_c_err_mm"], ukf["s_c_err_mm"])


@pytest.mark.slow
def test_a_skips_cleanly_without_the_smoother(kernel_env):
    r = run_notebook("a_filter_vs_smoother", prelude="import sys\nsys.modules['bayes_proprio.smoothing'] = None")
    assert "SessionSmoother is not available" in r["skipped"]
    assert "experiments" not in r


@pytest.mark.slow
def test_b_consistency(kernel_env):
    r = run_notebook("b_consistency")
    assert r["_figures"] >= 1
    s = r["summary"]["ukf"]
    assert r["n_runs"] == len(s["coverage95_runs"]) == len(set(r["seeds"])) == 4
    for k in (
        "coverage95_runs",
        "nees_runs",
        "nees_force_runs",
        "nees_s_c_runs",
        "nis_per_dof_runs",
        "mc_nees_mean",
        "mc_nees_bounds",
        "mc_nees_share_inside",
        "coverage95_runs_ci",
    ):
        assert finite(s[k]), (k, s[k])
    assert all(0 < c <= 1 for c in s["coverage95_runs"])
    cp = s["coverage95_pooled"]
    assert cp["ci"][0] <= cp["value"] <= cp["ci"][1] and cp["n"] > 1000
    lo, hi = s["mc_nees_bounds"]
    assert lo < 1.0 < hi  # chi2(4N)/(4N) bounds
    assert 0.0 <= s["mc_nees_share_inside"] <= 1.0
    assert all(v > 0 for v in s["nees_runs"] + s["nis_per_dof_runs"])
    assert s["nis_pooled"]["value"] > 0 and s["nis_pooled"]["bounds"][0] < 1.0 < s["nis_pooled"]["bounds"][1]


@pytest.mark.slow
def test_c_sensitivity(kernel_env):
    r = run_notebook("c_sensitivity")
    assert r["_figures"] >= 1
    sw, lv = r["sweeps"], r["levels"]
    assert finite(sw)
    force_vs_noise = [sw["noise"][str(k)]["force_err_g"] for k in lv["noise"]]
    assert all(a < b for a, b in zip(force_vs_noise, force_vs_noise[1:])), force_vs_noise  # more noise, larger error
    for design in ("stiffness", "offset"):  # a larger design error, a larger location error
        e = [sw[design][str(k)]["s_c_err_mm"] for k in lv[design]]
        assert all(a < b for a, b in zip(e, e[1:])), (design, e)
    # calibrated online from the free bend, a 10% offset error leaves a fraction of its raw effect
    worst = str(lv["offset"][-1])
    assert sw["offset_calibrated"][worst]["s_c_err_mm"] < 0.3 * sw["offset"][worst]["s_c_err_mm"], sw


@pytest.mark.slow
def test_d_reset_passive_active(kernel_env):
    r = run_notebook("d_reset_passive_active")
    assert r["_figures"] >= 1
    t = r["s_c_error"]
    assert finite(t["ukf"])
    assert finite([w["s_c_err_mm"] for w in t["baseline"].values()])
    for w in t["ukf"].values():
        assert w["n"] > 100
    # the reset pins the friction state, and the location improves
    assert t["ukf"]["after_reset"]["eta0_err"] < t["ukf"]["before_reset"]["eta0_err"]
    assert t["ukf"]["after_reset"]["s_c_err_mm"] < t["ukf"]["before_reset"]["s_c_err_mm"]
    assert r["reset_gain_ukf"] > 1.0
    assert t["baseline"]["after_reset"]["s_c_err_mm"] < t["baseline"]["before_reset"]["s_c_err_mm"]


@pytest.mark.slow
def test_e_multiple_contacts(kernel_env):
    r = run_notebook("e_multiple_contacts")
    assert r["_figures"] >= 1
    tab = r["table"]
    assert finite(tab)
    for twin in ("shipped twin", "exact twin"):
        two, one = tab[f"two / {twin}"]["two_contacts"], tab[f"single / {twin}"]["two_contacts"]
        assert two["nis_per_dof"] > 1.5 * one["nis_per_dof"], (twin, two, one)  # the second contact shows
        assert two["mismatch_frac"] > 0.5, (twin, two)
        for window in ("one_contact", "two_contacts"):  # and a single contact is not flagged
            assert tab[f"single / {twin}"][window]["mismatch_frac"] < 0.2, (twin, window)
        # before the second contact the two runs are the same run
        assert tab[f"two / {twin}"]["one_contact"] == tab[f"single / {twin}"]["one_contact"]
    for per in tab.values():
        for w in per.values():
            assert w["force_err_g"] < 1.5  # the paper's resultant error bound


@pytest.mark.slow
def test_f_crlb(kernel_env):
    r = run_notebook("f_crlb")
    assert r["_figures"] >= 2
    for k in ("crlb_force_g", "crlb_s_c_mm", "rmse_force_g", "rmse_s_c_mm", "reported_sd_s_c_mm", "run_sd_end_s_c_mm"):
        assert finite(r[k]), k
    assert r["crlb_s_c_mm"] > 0 and all(v > 0 for v in r["crlb_force_g"])
    assert r["crlb_s_c_eta_known_mm"] <= r["crlb_s_c_mm"] * (1 + 1e-9)  # knowing eta cannot lose information
    assert r["single_update_sd_s_c_mm"] > r["crlb_s_c_mm"]
    # no unbiased estimator beats the bound; the filter's RMSE includes a bias, so it is above
    assert all(x >= 1.0 for x in r["rmse_over_crlb"]), r["rmse_over_crlb"]
    # the decoupling does not clip the slack cable's tension noise: no rectification bias in F_z
    pred, meas = r["rectification_bias_force_g"][2], r["mean_error_force_g"][2]
    assert abs(pred) > 0.5 and abs(meas) < 0.3 * abs(pred), (meas, pred)
    for noise, d in r["torque_share"].items():
        for kind, vals in d.items():
            assert len(vals) == len(r["s_c_grid_mm"])
            assert all(-1e-9 <= v <= 1 + 1e-9 for v in vals), (noise, kind, vals)


@pytest.mark.slow
def test_g_two_contacts(kernel_env):
    r = run_notebook("g_two_contacts")
    assert r["_figures"] >= 1
    # one hold: at most five informative rows for six in-plane unknowns, fewer with eta unknown
    for key, d in r["hold"].items():
        assert d["rank6"] <= 5, key
    assert r["hold"]["sensors/eta_unknown"]["rank6"] < r["hold"]["sensors/eta_known"]["rank6"]
    # a sweep adds information; knowing the first contact (a sequential onset) most of all
    g = r["grid_summary"]
    assert g["sensors/sweep"]["rank6_max"] == 6 and g["sensors/hold"]["rank6_max"] <= 5
    assert g["model/onset"]["identifiable"] > 0 and g["model/hold"]["identifiable"] == 0
    # the model's error allowance hides what the sensors alone would see
    for name in ("model", "sensors"):
        assert all(t["lambda"] >= 0 for t in r["detectability"] if t["noise"] == name)
    lam = {(t["s1"], t["s2"], t["noise"], t["eta_prior_sd"]): t["lambda"] for t in r["detectability"]}
    assert lam[(16.0, 8.0, "model", 0.05)] < 0.1 * lam[(16.0, 8.0, "sensors", 0.05)]
