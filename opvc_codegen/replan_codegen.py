"""The re-plan of ``opvc_replan`` inside the compiled step (beyond the paper): the CasADi
formulation of its pieces and the generated library ``opvc_replan`` (built on first use).

Every R ms the step re-solves the TOPP (23)-(27) over the remaining path from its (s, ṡ) on the
corrected model (:class:`opvc_runtime.control.replan.OPVCReplan` is the Python reference of the
same loop). Three CasADi functions are the formulation, written into C:

* ``joint``: per joint, θ = clip(S_dτ / (S_ττ + (1 − λ) ρ²), θ_min, θ_max) of opvc_robust's
  estimator sums, r̂, the noise σ̂ = √σ̂², the half range h and middle μ of the limits;
* ``model``: per interval and joint, the torque model τ = m a + c b̄ + g of the TOPP on the
  corrected model (1 + θ)⊙(Γ1 a + Γ2 b̄ + G) + r̂ with the limits shrunk by the noise margin
  m_k = min(max(κ_k σ̂, f_k h), β h) (κ_k = κ_σ, times ``plan_margin_critical`` in the weighted
  critical regions; f_k = ``plan_margin_floor`` there, 0 elsewhere), written on the nominal limits as the model scaled about μ by h/(h − m_k)
  (:meth:`opvc_runtime.control.replan.OPVCReplan.plan_model`);
* ``cell``: per horizon cell and joint, the scalable torque Γ1 s̈_r + Γ2 ṡ_r² = A0 + A1 w + A2 w²
  of the OPVC rows (34) on the new profile (:func:`opvc_codegen.topp.ToppProfile.horizon_tables`).

The loop (start node, the solves with their warm start and fallback, the switch L steps later)
is the C template ``templates/replan.c``; it calls the opvc_robust kernel's row entry and the
tridiagonal TOPP (:mod:`opvc_codegen.topp_fast`) through function pointers, so one library
serves every robot, law and grid size.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import casadi as ca

from .artifacts import Artifact, fill, sha256_text, template
from .topp_fast import SET_TOL

NAME = "opvc_replan"
GENERATOR_VERSION = "replan/1"
TEMPLATES = ("replan.c", "replan.h")
#: the parameters of ``joint`` after its six per-joint inputs, in the spec's order
JOINT_PARAMS = ("lam", "reg2", "theta_min", "theta_max", "margin_sigma", "margin_headroom")


@lru_cache(maxsize=1)
def functions() -> tuple[ca.Function, ca.Function, ca.Function]:
    """(joint, model, cell) as CasADi functions (the module docstring)."""
    S_dt, S_tt, var_r, r_hat, tmax, tmin = (ca.SX.sym(k) for k in ("S_dt", "S_tt", "var_r", "r_hat", "tau_max", "tau_min"))
    lam, reg2, th_lo, th_hi = (ca.SX.sym(k) for k in JOINT_PARAMS[:4])
    theta = ca.fmin(ca.fmax(S_dt / (S_tt + (1 - lam) * reg2 + 1e-300), th_lo), th_hi)
    joint = ca.Function(f"{NAME}_joint", [S_dt, S_tt, var_r, r_hat, tmax, tmin, lam, reg2, th_lo, th_hi],
                        [1 + theta, r_hat, ca.sqrt(var_r), 0.5 * (tmax - tmin), 0.5 * (tmax + tmin)],
                        ["S_dt", "S_tt", "var_r", "r_hat", "tau_max", "tau_min", *JOINT_PARAMS[:4]],
                        ["g1", "r", "sigma", "half", "mid"])
    g1, r, G1, G2, G, sigma, h, mu, kap, head, floor = (ca.SX.sym(k) for k in (
        "g1", "r", "Gamma1", "Gamma2", "G", "sigma", "half", "mid", "kappa", "margin_headroom", "floor"))
    m = ca.fmin(ca.fmax(kap * sigma, floor * h), head * h)
    k = h / (h - m)
    model = ca.Function(f"{NAME}_model", [g1, r, G1, G2, G, sigma, h, mu, kap, head, floor],
                        [k * (g1 * G1), k * (g1 * G2), mu + k * ((g1 * G + r) - mu)],
                        ["g1", "r", "Gamma1", "Gamma2", "G", "sigma", "half", "mid", "kappa", "margin_headroom",
                         "floor"], ["m", "c", "g"])
    a, b0, b1, L1, dL1, L2, dL2 = (ca.SX.sym(k) for k in ("a", "b0", "b1", "Gamma1", "dGamma1", "Gamma2", "dGamma2"))
    cell = ca.Function(f"{NAME}_cell", [a, b0, b1, L1, dL1, L2, dL2],
                       [a * L1 + b0 * L2, a * dL1 + b1 * L2 + b0 * dL2, b1 * dL2],
                       ["a", "b0", "b1", "Gamma1", "dGamma1", "Gamma2", "dGamma2"], ["A0", "A1", "A2"])
    return joint, model, cell


@lru_cache(maxsize=1)
def formulation_hash() -> str:
    """sha256 of the three functions and the templates."""
    return sha256_text("\n".join([GENERATOR_VERSION, repr(SET_TOL), *(f.serialize() for f in functions()),
                                  *(template(t) for t in TEMPLATES)]))


def generate() -> dict[str, str]:
    """filename → text of the generated library (byte-identical on regeneration)."""
    joint, model, cell = functions()
    hsh = formulation_hash()
    cg = ca.CodeGenerator(f"{NAME}.c", {"with_header": False})
    for f in (joint, model, cell):
        cg.add(f)
    kw = dict(NAME=NAME, HASH=hsh, GUARD=f"{NAME.upper()}_H", JOINT=joint.name(), MODEL=model.name(),
              CELL=cell.name(), SET_TOL=repr(SET_TOL))
    for key, f in (("JOINT", joint), ("MODEL", model), ("CELL", cell)):
        kw[f"{key}_SZW"], kw[f"{key}_SZIW"] = f.sz_w(), f.sz_iw()
    banner = f"/* {NAME}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
    return {f"{NAME}.c": banner + cg.dump() + fill("replan.c", **kw), f"{NAME}.h": fill("replan.h", **kw)}


def artifact() -> Artifact:
    return Artifact(NAME, c_file=f"{NAME}.c", links="libm-pthread",
                    exports=tuple(f"{NAME}_{k}" for k in ("create", "reset", "row", "get_info", "free",
                                                          "formulation_hash")),
                    produce=generate, formulation=formulation_hash,
                    description="opvc_replan's re-plan inside the compiled step: the TOPP re-solved "
                                "on the corrected model every R ms (beyond the paper)")


def source_dir() -> Path:
    """The build-cache folder of the generated sources (written on first use), keyed by the
    formulation hash."""
    from .artifacts import MANIFEST, cache_root
    from .codegen import generate_on_first_use

    out = Path(cache_root()) / "generated" / f"{NAME}-{formulation_hash()[:16]}"
    if (out / MANIFEST).is_file():
        return out
    return generate_on_first_use(artifact(), out, "the compiled re-plan of opvc_replan")


def register() -> None:
    """Register the library in :data:`opvc_codegen.codegen.ON_DEMAND` (idempotent)."""
    from . import codegen

    codegen.register_on_demand(NAME, source_dir)
